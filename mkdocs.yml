site_name: labrig
site_description: Active vibration suppression experiments on piezo-actuated flexible structures
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default

validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Rigs and calibrations: rigs.md
      - Runs and live view: runs.md
      - Live dashboards: live.md
      - The real-time worker: realtime.md
      - Identification: identification.md
      - Models and the ANSYS route: models.md
      - Experimental modal analysis: modal.md
      - Synthesis: synthesis.md
      - The lab's experiments: experiments.md
      - Hardware backends: hardware.md
  - Reference:
      - Run files: run-file.md
      - CAN amplifier protocol: canamp-protocol.md
      - Physics: physics.md
      - Dependencies: dependencies.md
      - API:
          - api/index.md
          - The package and the command line: api/labrig.md
          - Rigs, loops and controllers: api/rig.md
          - Runs, run files and live view: api/runs.md
          - Models: api/models.md
          - Identification: api/ident.md
          - Synthesis: api/synthesis.md
          - Analysis, sampled loops, modal testing and clusters: api/analysis.md
          - Drivers: api/drivers.md
  - Results: results.md
  - Changelog: changelog.md
