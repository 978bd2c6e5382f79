# The documentation site: `mkdocs build --strict` (tests/test_docs.py), `mkdocs serve` to preview.
# The home page is the README; the environment, experiment and API pages are generated at
# build time by docs/hooks.py from the package itself (docstrings, registered ids, spaces),
# so they cannot drift from the code.
site_name: nmpc_gym
site_description: Real-time NMPC safety filters and Gymnasium environments (Pendubot, Crazyflie, MikroKopter)
repo_url: ""
docs_dir: docs
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
  palette:
    primary: indigo
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/griffe_doctest.py:DoctestFences
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
not_in_nav: |
  /figures/*
