# Documentation site: the pages in docs/ and an API reference generated from the docstrings
# (mkdocstrings, numpy style). Build: `mkdocs build --strict` (tests/test_docs_build.py).
# Nothing is fetched at build or view time: the theme's web fonts are off and search is local.
site_name: brachiation-cosim
site_description: Co-simulation and linear MPC of an underactuated three-link brachiation robot.
docs_dir: docs
site_dir: site
use_directory_urls: false
strict: true
# docs/*.py is the build's own code (the griffe extension), not a page.
exclude_docs: |
  /*.py

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - toc.follow

nav:
  - Architecture: architecture.md
  - What a run writes: outputs.md
  - Controllers:
      - The tuned controller: tuned_controller.md
      - The grasp_window controller: grasp_window_controller.md
      - Reproducing the paper: paper_reproduction.md
      - What a slow grasp allows: capture_limits.md
      - Linear against nonlinear MPC: nmpc_comparison.md
  - Evaluation:
      - Robustness: robustness.md
      - Campaigns: campaigns.md
      - Benchmarks: benchmarks.md
      - The FMU under attack: fuzzing.md
  - API reference:
      - reference/index.md
      - Flat API: reference/api.md
      - model: reference/model.md
      - cosim: reference/cosim.md
      - results: reference/results.md
      - config: reference/config.md
      - fmu: reference/fmu.md
      - errors: reference/errors.md
      - compare: reference/compare.md
      - controllers:
          - base: reference/controllers/base.md
          - paper_lmpc: reference/controllers/paper_lmpc.md
          - tuned: reference/controllers/tuned.md
          - tuned_gaits: reference/controllers/tuned_gaits.md
          - tuned_reference: reference/controllers/tuned_reference.md
          - swing_planner: reference/controllers/swing_planner.md
          - swing_continuation: reference/controllers/swing_continuation.md
          - gait: reference/controllers/gait.md
          - discrete_model: reference/controllers/discrete_model.md
          - grasp_window: reference/controllers/grasp_window.md
          - grasp_window_problem: reference/controllers/grasp_window_problem.md
          - grasp_window_settings: reference/controllers/grasp_window_settings.md
          - replan_worker: reference/controllers/replan_worker.md
          - grasp_window_nmpc: reference/controllers/grasp_window_nmpc.md
          - estimation: reference/controllers/estimation.md
          - lmpc_core: reference/controllers/lmpc_core.md
          - nmpc: reference/controllers/nmpc.md
      - analysis:
          - reference/analysis/index.md
          - linear: reference/analysis/linear.md
          - linearizations: reference/analysis/linearizations.md
          - trajectory: reference/analysis/trajectory.md
          - report: reference/analysis/report.md
          - capture_limits: reference/analysis/capture_limits.md
          - energy_reference: reference/analysis/energy_reference.md
          - study: reference/analysis/study.md
          - figures: reference/analysis/figures.md
      - campaign:
          - reference/campaign/index.md
          - spec: reference/campaign/spec.md
          - runner: reference/campaign/runner.md
          - report: reference/campaign/report.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  not_found: warn
  anchors: warn

markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings' Sphinx roles and '::' literal blocks, rendered in Markdown.
            extensions:
              - docs/griffe_rst.py:SphinxRoles
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_if_no_docstring: false
