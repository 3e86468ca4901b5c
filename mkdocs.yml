# The manual: `mkdocs build --strict` (CI, .ci/run) fails on a broken link, a broken anchor
# or a page that is missing. The parameter reference is filled in by docs/hooks/parameters.py,
# the fault, gains, verb and metrics tables by docs/hooks/reference.py.
site_name: hydraulic_arc
site_description: >-
  Adaptive robust control (Yu & Qi 2014) of a hydraulic rotary servo axis: the law, the
  full-order plant, ROS 2 Jazzy nodes, MCAP recording, analysis, replay and commissioning.
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  /hooks/
hooks:
  - docs/hooks/parameters.py
  - docs/hooks/reference.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - content.code.copy
  palette:
    primary: blue grey
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  nav:
    not_found: warn
  links:
    not_found: warn
    anchors: warn
nav:
  - Home: index.md
  - Run on a rig:
      - Bring-up checklist: rig.md
      - Wiring a real driver: driver.md
      - Fault reference: faults.md
      - Troubleshooting: troubleshooting.md
      - Rig load check: rig-load.md
      - Real-time set-up: realtime.md
      - The loop in the controller's process: hardware.md
      - ROS 2 nodes: nodes.md
      - Parameters: parameters.md
  - Command line: cli.md
  - Commissioning: commissioning.md
  - Record, analyze, replay:
      - Recording, analysis and replay: recording.md
      - Foxglove and PlotJuggler layouts: layouts.md
  - Reproduce the paper:
      - The paper, reproduced: paper.md
      - Tuned gains: gains.md
  - Robustness:
      - Monte Carlo: montecarlo.md
      - Soak test: soak.md
  - Speed and tests:
      - Speed and benchmarks: speed.md
      - Tests: tests.md
      - Test reliability: reliability.md
  - Internals:
      - Equations to code: equations.md
      - Departures from the paper: departures.md
      - Code layout: layout.md
      - ROS 2 without a ROS install: ros_env_notes.md
