site_name: minattention
site_description: >-
  Minimum attention optimal control laws u = K(t)x + v(t) for nonlinear systems (Lee & Park,
  arXiv:1911.10135, IEEE Transactions on Automatic Control), in JAX.
docs_dir: docs
strict: true
exclude_docs: |
  requirements.txt
  hooks.py
  gen_*.py

hooks:
  - docs/hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
    - toc.follow

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Paper errata and choices: paper-errata-and-choices.md
  - Systems: systems.md
  - Density targets: density-targets.md
  - Studies at scale: studies.md
  - "Limits: control and state bounds": limits.md
  - Robustness of a saved law: evaluate.md
  - Architecture: architecture.md
  - Compilation cache: compilation-cache.md
  - Reference:
      - Config reference: config-reference.md
      - Output files: results-files.md
      - CLI reference: cli-reference.md
      - API reference: api.md
  - Troubleshooting: troubleshooting.md
  - GPU: gpu.md
  - "Sweeps: goals, attention weights": sweep.md
  - Sweeps on Ray: ray.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_if_no_docstring: false
            members_order: source
            heading_level: 3
            merge_init_into_class: true
            show_signature_annotations: false
            docstring_options:
              # docstrings give shapes and units, not Python types
              warn_missing_types: false

markdown_extensions:
  - attr_list
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
