# The docs site: `bash tools/dev.sh docs` builds it into build/site with --strict (a broken link or a page
# missing from the nav fails), and .ci/run runs that. The README is the front door; these pages hold the depth.
site_name: mwomr
site_description: NTSM path-following control of a four-Mecanum-wheel robot on an NI myRIO, with its host simulator
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: mkdocs
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
nav:
  - Home: index.md
  - Command line: cli.md
  - Where the paper is wrong or silent: paper.md
  - Verdicts that judge the laws: verdicts.md
  - Wheels, telemetry and MCAP: telemetry.md
  - The faithful world (MuJoCo): physics.md
  - The faithful world and its variation: world.md
  - Commissioning a robot: commissioning.md
  - Odometry calibration: odometry.md
  - The reality gap, attributed: reality-gap.md
  - Localisation transports: localization.md
  - Beyond the paper: beyond.md
  - Host-in-the-loop over CAN: can.md
  - "The authenticated bus: protocol": secoc-protocol.md
  - "The authenticated bus: hardening": secoc.md
  - Faults and safe stop: faults.md
  - Reliability, signals and real time: reliability.md
  - Timing budget: timing.md
  - Running on a myRIO: myrio.md
  - The target's cycle budget: target-budget.md
  - Figures that stay true: figures.md
  - Tests and the quick subset: testing.md
  - "Duplicate code: what stays and why": duplicates.md
