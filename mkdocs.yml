# The documentation site: `make docs` (mkdocs build --strict: every warning is an error). mkdocs rather than Sphinx:
# the pages are markdown already and read the same on GitHub, and mkdocstrings reads the ":param x:" docstrings.
site_name: sb3_recap
site_description: RECAP for Stable-Baselines3, with failure point detection and active intervention requests
docs_dir: docs
site_dir: site
# docs/ also holds the study's run records and the older editions' pages: the site is the current edition's
exclude_docs: |
  study_records*/
  study_60k/
  study_averaged_fit/
  flow_study/
# Links to the repository's own files (benchmarks/results/*.md, the run records) point outside docs/, so mkdocs
# cannot check them: tests/test_docs.py checks that every relative link of every page resolves to a file instead.
validation:
  links:
    not_found: info
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - User guide:
      - Commands and layout: guide/commands.md
      - RECAP: guide/recap.md
      - rl-zoo: guide/zoo.md
      - Failure point detection: guide/failure_points.md
      - Active intervention requests: guide/requests.md
      - The fleet and Ray: guide/fleet.md
      - SACfD: guide/sacfd.md
      - HG-DAgger: guide/hg_dagger.md
      - RecapReach-v0: guide/reach.md
      - Meta-World: guide/metaworld.md
      - Saving, loading and continuing: saving.md
      - Datasets and your own demonstrations: guide/datasets.md
  - The study:
      - Results: results.md
      - The reading: results_reading.md
      - In short: study_summary.md
      - RECAP's first measurements: recap.md
      - "Meta-World: results (sixth edition)": results_metaworld.md
      - "Meta-World: measurements": metaworld.md
      - Speed: speed.md
  - API reference:
      - Algorithms: api/algorithms.md
      - Policies: api/policies.md
      - Values and labels: api/labels.md
      - The human and requests: api/human.md
      - Ray: api/ray.md
      - Episodes and files: api/data.md
      - Environments: api/envs.md
      - rl-zoo and plots: api/zoo.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            members_order: source
            filters: ["!^_"]
            show_root_heading: true
            heading_level: 2
