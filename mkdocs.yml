# The documentation site: `make docs` builds it with `mkdocs build --strict` into site/ (git-ignored).
# It builds offline: no web fonts (theme.font: false), no plugin that fetches anything.
site_name: vvstrack
site_description: Monocular tracking of articulated objects from ring markers
docs_dir: docs
site_dir: site
use_directory_urls: false  # the built site opens from file:// as it is
strict: true
exclude_docs: |
  hooks/
  scripts/
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

theme:
  name: material
  font: false  # no Google Fonts: the build and the pages need no network
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      accent: indigo

hooks:
  - docs/hooks/cli_reference.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_section_style: list  # a table of parameters overflows the page
            docstring_options:
              # "fx, fy: ..." documents two parameters in one line (the package's style); the
              # signatures carry the types
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            members_order: source
            show_if_no_docstring: true
            filters: ["!^_"]
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Your own object: tutorials/own-object.md
      - Choosing a layout with design: tutorials/design.md
      - Calibration: tutorials/calibration.md
      - Recordings and live ROS 1 / ROS 2: tutorials/ros.md
      - From a C++ controller: tutorials/cpp.md
  - Concepts:
      - The method, mapped to the code: concepts/method.md
      - What ok means: concepts/ok.md
      - Filter and smoother: concepts/filter.md
      - Naming identical rings: concepts/naming.md
      - Conventions and frames: concepts/conventions.md
      - Architecture: concepts/architecture.md
  - Reference:
      - Command line: reference/cli.md
      - Files: reference/files.md
      - API:
          - Model and camera: reference/api/model.md
          - Estimator and State: reference/api/estimator.md
          - Tracker: reference/api/tracker.md
          - Detector: reference/api/detector.md
          - Sources and sinks: reference/api/io.md
  - Benchmarks: benchmarks.md
  - Limits: limits.md
  - Changelog: changelog.md
