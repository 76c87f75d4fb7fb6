# The docs site: `make docs` regenerates the reference pages from the code and builds it with
# warnings as errors (a broken link fails); the site lands in site/.
site_name: consensus-fleet
site_description: Robot fleet firmware (Kong et al. 2022) on CAN (CiA 402), zenoh and MAVLink, with its hardware-in-the-loop bench


docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  foxglove-layout.json
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Using it:
      - The HIL fleet: hil-fleet.md
      - Output files: output-files.md
      - Scenarios: scenarios.md
      - Networks: networks.md
      - Experiments (sweep, tune): experiments.md
      - Faults and robot loss: faults.md
      - Several hosts: hosts.md
      - Security: security.md
      - Safety layer: safety.md
      - Ground station: ground-station.md
      - Recordings and replay: recordings.md
      - robot_sim: robot-sim.md
      - Commands: commands.md
      - Testing your scenarios: testing-your-scenarios.md
  - Measured:
      - Benchmarks: benchmarks.md
      - The paper, reproduced: reproduction.md
      - Known limits: known-limits.md
  - Design:
      - Architecture: architecture.md
      - Development: development.md
      - Testing: testing.md
      - Changelog: changelog.md
  - Reference (generated):
      - Commands and flags: reference/cli.md
      - Scenario settings: reference/scenario.md
      - Firmware config file: reference/firmware-config.md
      - The drive's objects (EDS): reference/eds.md
