# The documentation site: `mkdocs serve` (live preview) or `mkdocs build --strict` (what
# tests/test_docs.py runs). Needs the docs extra: pip install ".[docs]".
site_name: satdrag_jax
site_description: >-
  Orbit evolution of artificial satellites under drag, lift and a lateral force: exact,
  averaged and asymptotic models in JAX.
docs_dir: docs
strict: true

# Broken anchors and links that are neither pages nor URLs fail the strict build too.
validation:
  links:
    anchors: warn
    unrecognized_links: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

# docs/hooks/ holds the build's own code, not pages.
exclude_docs: |
  hooks/

hooks:
  # The scenario reference (docs/scenario.md) generated from satdrag_jax.scenario.SCHEMA.
  - docs/hooks/schema.py
  # The notebooks (notebooks/*.ipynb) and the benchmark tables (benchmarks/results/*.md),
  # which live outside docs/, added to the site as they are.
  - docs/hooks/outside_files.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: false
  - pymdownx.inlinehilite
  # Equations as TeX between $...$ (inline) and $$...$$ (displayed), typeset by MathJax.
  - pymdownx.arithmatex:
      generic: true

# MathJax's settings, then MathJax itself from its CDN: the built pages link it, so the build
# needs no network; a reader's browser fetches it.
extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocs-jupyter:
      # Only the notebooks: the default would also take every .py file as a page.
      include: ["*.ipynb"]
      execute: false
      include_source: false
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # Read the package from this checkout, not from wherever it is installed.
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # The docstrings give types and units in words, not annotations; and a few
              # document several parameters in one entry ("e, e0: as in ...").
              warn_missing_types: false
              warn_unknown_params: false
              # A "Returns:" section is one description in prose, not "name: text" items.
              returns_multiple_items: false
              returns_named_value: false
            show_source: false
            members_order: source
            filters: ["!^_"]
            # Every public name is an anchor, documented or not, so a cross-reference to a
            # constant or a NamedTuple field resolves.
            show_if_no_docstring: true
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            heading_level: 2
            merge_init_into_class: false
            show_signature_annotations: false
            separate_signature: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The scenario file: scenario.md
  - The models: models.md
  - The paper, equation by equation: paper.md
  - Atmosphere: atmosphere.md
  - Sweeps and Monte Carlo: studies.md
  - Re-entry of a real object: reentry.md
  - Fitting an observed decay: fitting.md
  - The thermosphere from many decays: population.md
  - Derivatives: differentiation.md
  - Motion about the centre of mass: attitude.md
  - Lift control: control.md
  - Validation: validation.md
  - Benchmarks:
      - benchmarks.md
      - Accuracy: benchmarks/results/accuracy.md
      - All models, batch of 1024: benchmarks/results/models_speed.md
      - Exact model speed: benchmarks/results/exact_speed.md
      - Adaptive solver in a batch: benchmarks/results/adaptive_batch.md
      - Against peer integrators: benchmarks/results/peers.md
      - Peers, quick run: benchmarks/results/peers-quick.md
      - Gradient cost: benchmarks/results/gradient_cost.md
      - Fit speed: benchmarks/results/fit_speed.md
      - Re-entry hindcasts: benchmarks/results/reentry_hindcast.md
      - Re-entry hindcasts, before and after: benchmarks/results/reentry_hindcast_compare.md
      - Eccentric decays: benchmarks/results/eccentric_decays.md
      - Re-entry speed: benchmarks/results/reentry_speed.md
      - The thermosphere from many decays: benchmarks/results/density_population.md
      - NRLMSIS's daily inputs: benchmarks/results/msis_inputs.md
      - Fit convergence: benchmarks/results/fit_convergence.md
      - Monte Carlo speed: benchmarks/results/study_speed.md
      - Monte Carlo on Dask: benchmarks/results/dask_study.md
  - Dependencies: dependencies.md
  - Notebooks:
      - notebooks/01_reproduce_the_paper.ipynb
      - notebooks/02_monte_carlo_lifetime.ipynb
      - notebooks/03_fit_scale_height.ipynb
      - notebooks/04_attitude_resonance.ipynb
      - notebooks/05_real_atmosphere.ipynb
      - notebooks/06_your_own_satellite.ipynb
  - API reference:
      - api/index.md
      - Scenario and parameters: api/scenario.md
      - Runner and results: api/runner.md
      - Dynamics: api/dynamics.md
      - Atmosphere: api/atmosphere.md
      - Integrators: api/integrate.md
      - Propagators: api/propagators.md
      - Studies: api/studies.md
      - Estimation: api/estimation.md
      - Re-entry prediction: api/reentry.md
      - Control: api/control.md
      - Plotting: api/plotting.md
      - Command line: api/cli.md
