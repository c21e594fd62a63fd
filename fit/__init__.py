"""fit: identification of the BS129 model from recorded traces (`python -m fit`)."""
