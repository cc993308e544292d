# The documentation site: `make docs` builds it into site/ (offline), `make test` builds it with
# --strict (every warning an error). Why MkDocs + Material + mkdocstrings rather than Sphinx:
# the pages are Markdown already (README, docs/*.md, and the env docstrings are written in
# Markdown with Gymnasium's section headings), so MkDocs renders them as they are; Sphinx would
# need MyST and a second markup for the API. mkdocstrings' Python handler (griffe) reads the
# docstrings statically, without importing torch or numba, so a strict build takes seconds.
site_name: remus100-gym
site_description: Gymnasium environments and learned surrogates of the REMUS 100 AUV
docs_dir: docs
site_dir: site
use_directory_urls: false   # the built site works from the file system, offline
strict: false               # `mkdocs build --strict` in make test
exclude_docs: |
  results/full/report.md
  results/sweep/
  hooks.py
not_in_nav: |
  api/*.md

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest
  font: false               # no web fonts: the site reads offline
  palette:
    primary: indigo

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 1
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]

hooks:
  - docs/hooks.py

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: README.md
  - Getting started: getting-started.md
  - Environments:
      - Remus100-v0: envs/remus100.md
      - Tasks: envs/tasks.md
      - Remus100Surrogate-v0: envs/surrogate.md
  - Guides:
      - Learned models: models.md
      - Control and planning: control.md
      - Your own vehicle: own-vehicle.md
      - Examples: examples.md
      - In depth: details.md
  - Results:
      - Accuracy: results.md
      - Speed: benchmarks.md
  - Reference:
      - API: api/index.md
      - Design: design.md
      - File formats: file-formats.md
      - The vehicle model: remus100-model.md
      - The GP maths: mogp-math.md
      - The paper's protocol: paper-protocol.md
      - Gymnasium and SB3 conventions: ecosystem.md
      - Writing the docs: contributing.md
  - Changelog: changelog.md
