site_name: stability-nav
site_description: Stability-aware navigation for wheeled off-road robots (C3 labels, IMUNet estimator, MuJoCo trials, RL, planning)
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  _hooks/

hooks:
  - docs/_hooks/api_mirror.py
  # API pages (one per package, every module on disk) and the command reference of cli.md, generated.
  - docs/_hooks/reference.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # build/api_mirror is made by docs/_hooks/api_mirror.py: the package laid out by its import names.
          paths: [build/api_mirror]
          options:
            docstring_style: google
            # The docstrings document some parameters in groups ("x, y: ..."), which griffe cannot match one
            # by one: render them as written instead of warning.
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

nav:
  - Overview: index.md
  - Install: install.md
  - Simulation: simulation.md
  - Labels and Table I: labels.md
  - Estimator: estimator.md
  - Environment and RL: rl.md
  - Planning: planning.md
  - Path labels: path_labels.md
  - Command line: cli.md
  - Results: results.md
  # One page per package of [tool.setuptools] packages, filled in by docs/_hooks/reference.py.
  - API reference: []
