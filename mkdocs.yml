site_name: bushframe
site_description: Nonlinear dynamics of hydraulic bushings with fractionally damped compliance elements
docs_dir: docs
strict: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Installing: install.md
  - Tutorials:
      - Author a model variant: tutorials/dual-track.md
      - Write an element plugin: tutorials/plugin.md
      - Fit a model to measurements: tutorials/fitting.md
      - Which physics does my bushing have?: tutorials/which-physics.md
      - Design and tolerance studies: tutorials/design-study.md
  - Theory: theory.md
  - Architecture: architecture.md
  - Command line: cli.md
  - Writing element plugins: plugins.md
  - Reference:
      - Model file: reference/model-file.md
      - Data files: reference/data-files.md
      - Element catalogue: reference/elements.md
      - Command line options: reference/cli.md
      - Solvers: reference/solvers.md
      - Python API: reference/api.md

theme:
  name: material
  font: false            # system fonts: the site loads nothing from other hosts
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

# MathJax is served from the site itself (no CDN), so the equations render
# offline: the hook installs the version pinned in package-lock.json from the
# npm registry (`npm ci`) and copies it into SITE/javascripts/mathjax/.
extra_javascript:
  - javascripts/mathjax.js
  - javascripts/mathjax/tex-mml-chtml.js

hooks:
  - docs/javascripts/mathjax_offline.py

exclude_docs: |
  javascripts/*.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            separate_signature: true
            show_signature_annotations: false
            heading_level: 2
            merge_init_into_class: true
