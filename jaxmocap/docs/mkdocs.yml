# The jaxmocap documentation. Build from the repository root:
#   mkdocs build --strict -f jaxmocap/docs/mkdocs.yml -d /tmp/jaxmocap-site
# (tests/test_docs.py does this; --strict turns every warning below into a failure).
site_name: jaxmocap
site_description: Inertial motion capture of the human lower body in pure, differentiable JAX
# MkDocs refuses a docs_dir that is the config's own folder: the pages live one level down.
docs_dir: pages
theme:
  name: mkdocs
  navigation_depth: 3
use_directory_urls: false
# benchmarks/results/*.md|json copied into the site under results/, so the benchmarks page
# links to the files themselves (hooks.py)
hooks:
  - hooks.py
not_in_nav: |
  /results/*
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
nav:
  - Home: index.md
  - The command line: commands.md
  - Conventions: conventions.md
  - Trial files and exports: trial-format.md
  - Real datasets: datasets.md
  - Stages:
      - Orientation: orientation.md
      - Alignment, skeleton and kinematics: kinematics.md
      - Gait and stance: gait.md
      - Displacement: displacement.md
  - Calibration: calibration.md
  - Simulator: simulator.md
  - Live serial recording: serial.md
  - Cohorts: cohorts.md
  - Real walks and the defaults: real-walks.md
  - Benchmarks:
      - Results at a glance: results.md
      - Every results file: benchmarks.md
  - Development: development.md
