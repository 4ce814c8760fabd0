site_name: asr-gateway
site_description: ASR-to-motor torque adaptation gateway for a fully electric vehicle, with the simulated vehicle that closes its loop
docs_dir: docs
# Build output stays under build/ (ignored), as every other generated file does.
site_dir: build/site
theme:
  name: readthedocs
nav:
  - Home: index.md
  - Architecture: architecture.md
  - CAN frames and codec: frames.md
  - Configuration: configuration.md
  - Adaptation core: core.md
  - Service and operations: service.md
  - CAN bus: bus.md
  - Telemetry (MQTT): telemetry.md
  - Log replay: replay.md
  - Simulation: simulation.md
  - Vehicle models: vehicle-models.md
  - Yaw stability control: ysc.md
  - Model validation: validate.md
  - SocketCAN tests (vcan): vcan.md
  - The unit under systemd: systemd-guest.md
  - Measurements: measurements.md
  - Decisions: decisions.md
  - Development: development.md
# Every check a warning, so that `mkdocs build --strict` fails on a broken link or anchor.
validation:
  omitted_files: warn
  not_found: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - toc:
      permalink: false
  - tables
  - fenced_code
