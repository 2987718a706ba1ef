# The documentation site: `pip install -e ".[docs]" && mkdocs build --strict` (into site/),
# `mkdocs serve` to browse it; tests/test_docs_site.py builds it with --strict.
site_name: rangeswarm
site_description: Consensus with variable communication ranges, simulated and emulated over Zenoh
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: dark theme}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: light theme}
markdown_extensions:
  - tables
  - admonition
  - toc: {permalink: true}
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: google
            show_if_no_docstring: false
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - The model:
      - Semantics: semantics.md
      - Range policies: policies.md
  - Using it:
      - Python API: api.md
      - API reference: reference.md
      - Stress tests and sweeps: stress.md
      - Recordings and figures: viz.md
      - Runs and their directories: runs.md
      - File formats: formats.md
      - Deployment: deploy.md
  - Results:
      - Results: results.md
      - Benchmarks: benchmarks.md
  - Inside:
      - Architecture: architecture.md
      - The emulator: emulator.md
      - Development: development.md
