# The docs site: `pip install -e '.[docs]' && mkdocs build --strict` (tests/test_docs.py builds it the same way).
# Pages are plain Markdown in docs/. A new page is one line in `nav`; a page left out of it fails the strict
# build (validation.nav.omitted_files). The command-line and Python API references are generated at build time
# by docs/_tools/hooks.py from the argparse parsers and the docstrings, so they cannot go stale.
site_name: canhil
site_description: CAN-bus hardware-in-the-loop emulator with bit-exact bus timing
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  /_tools/

theme:
  name: material
  font: false  # the system's fonts: no request to a font service, the site works offline
  features:
    - navigation.sections
    - content.code.copy

hooks:
  - docs/_tools/hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions: [docs/_tools/roles.py]  # Sphinx roles in the docstrings shown as code
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2
            filters: ["!^_"]
            show_if_no_docstring: false

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

extra:
  # The packages of the Python API reference, one page each (generated): a new public package is one line.
  api:
    - canhil.errors
    - canhil.bus
    - canhil.codec
    - canhil.clock
    - canhil.vehicle
    - canhil.control
    - canhil.secure
    - canhil.trace
    - canhil.ecu
    - canhil.paper
    - canhil.codesign
    - canhil.study
    - canhil.hil
    - canhil.fmu
    - canhil.view

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts and glossary: concepts.md
  - How-to:
      - Reproduce the paper: paper.md
      - Analyse a bus: bus-analysis.md
      - Run the loop: simulation.md
      - Plants (single track, multi-body, FMU): plants.md
      - Two processes and real time: real-time.md
      - Review a trace: trace-review.md
      - Design a controller: controllers.md
      - Co-design network and controller: codesign.md
      - Design studies: studies.md
      - Attacks and SecOC: attacks.md
      - Key files: key-files.md
      - DBC files and logs, as cantools reads them: dbc-and-cantools.md
      - Test your own controller: your-controller.md
      - Watch the loop live: live-view.md
  - Your network: network.md
  - The wire protocol: protocol.md
  - Architecture: architecture.md
  - Results:
      - Paper reproduction: paper-results.md
      - Benchmarks: benchmarks.md
      - Recorded results: history.md
  - Reference:
      - Command line: reference/cli.md
      - Python API: reference/api/index.md
  - Writing these docs: writing-docs.md
