# The documentation site: mkdocs build --strict (CI runs it through tests/test_docs.py).
site_name: cable-wind-bench
site_description: A four-cable suspended robot in wind, as a Gymnasium benchmark.
docs_dir: docs
strict: true
exclude_docs: |
  hooks.py
  griffe_runtime.py

theme:
  name: material
  font: false  # system fonts: the site loads nothing from elsewhere
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # Static analysis (nothing imported, fast), except for the docstrings that
            # are completed at import (the env's observation tables): those are read
            # from the imported object. A field's trailing comment (its unit) is its
            # docstring.
            extensions:
              - docs/griffe_runtime.py:RuntimeDocstrings
              - docs/griffe_runtime.py:FieldComments
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_bases: true
            members_order: source
            heading_level: 2
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Environment:
      - CableRobot-v0: environment.md
      - Vector env: vector-env.md
      - CableRobotResidual-v0: residual-env.md
      - Parameters: parameters.md
  - Scenarios:
      - Catalogue: scenarios.md
      - Scenario files: scenario-files.md
      - The audit: audit.md
      - Stress ladders: stress.md
  - Benchmark:
      - Evaluate: evaluate.md
      - Bring your own: bring-your-own.md
      - Submit an entry: submit.md
      - Scoring: scoring.md
      - Bad input: bad-input.md
      - Model files and trust: security.md
  - Results: results.md
  - Baselines:
      - Controllers and tuning: baselines.md
      - MPC: mpc.md
  - Learning agents: agents.md
  - Development:
      - Development: development.md
      - Architecture: architecture.md
      - Testing: testing.md
      - Mutation testing: mutation.md
      - Performance: performance.md
      - Extending: extending.md
      - Dependencies and why: dependencies.md
  - Design notes: design.md
