site_name: pantojax API reference
docs_dir: docs/api
site_dir: site
strict: true
nav:
  - Overview: index.md
  - Model core (pantojax): core.md
  - Datasets (pantojax.data): data.md
  - Studies (pantojax.studies): studies.md
  - Command line (pantojax.cli): cli.md
  - Fit and diagnosis (fit): fit.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            # The docstrings name types in words and document related parameters together
            # ("stiffness, damping: ..."); the annotations live in the signatures.
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
