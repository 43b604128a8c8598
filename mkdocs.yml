site_name: sioc
site_description: Symplectic instantaneous optimal control for robots modelled as multibody DAEs
repo_url: https://example.invalid/sioc
strict: true
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Your own robot: own-robot.md
  - Tutorials: tutorials.md
  - Paper vs sioc: paper-vs-sioc.md
  - Performance: performance.md
  - API reference:
      - Top level (sioc): api/sioc.md
      - Model: api/model.md
      - Compiled model: api/compiled.md
      - Integrators: api/integrators.md
      - Controllers: api/controllers.md
      - Plants: api/plants.md
      - Experiments: api/experiments.md
      - Paper reproductions: api/reproduce.md
      - Results and interfaces: api/results.md
      - Errors: api/errors.md
      - Command line: api/cli.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_signature_annotations: false
            members_order: source
            heading_level: 2
            filters: ["!^_"]
            show_if_no_docstring: false
