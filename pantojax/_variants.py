"""Model variants the studies compare with the thesis model, written as `Effect`s so the
vector field and the solver stay the same: a linear head suspension (Figs. 2.16-2.17)."""

import equinox as eqx
import jax.numpy as jnp

from ._custom_types import Array
from ._params import _f
from ._rig import Effect, EffectTerms
from ._static import static_suspension_force
from ._suspension import rest_deflection, spring_force


class LinearSuspension(Effect):
    """Replaces the stop law (3.1) by the linear break-away spring K_h at the same preload:
    F_h = F_h0 - K_h (z - z_rest), where F_h0 is the static suspension force at `height` and
    z_rest the stop law's rest deflection, so the rest state is unchanged (Figs. 2.16-2.17).
    Adds the difference as a suspension force; damping and Coulomb friction are kept."""

    height: Array = eqx.field(converter=_f)  # m, the operating height the preload is for

    def terms(self, model, kin, a, F_h, F_c) -> EffectTerms:
        Fh0 = static_suspension_force(model, self.height)
        z_rest = rest_deflection(model.head, Fh0)
        linear = Fh0 - model.head.Kh * (kin.z - z_rest)
        z = jnp.zeros(())
        return EffectTerms(z, z, linear - spring_force(model.head, kin.z), z, z, jnp.zeros((0,)))
