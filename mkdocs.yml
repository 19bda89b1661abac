site_name: formation-env
site_description: >-
  Multi-robot formation control with collision avoidance: a PettingZoo/Gymnasium
  environment of unicycle robots, analytic baselines, learned agents and a benchmark.
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - toc.follow
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

# The hook drops API directives of modules that are not (yet) in the tree, so a page
# may list a module before it lands; the hooks folder is not part of the site.
hooks:
  - docs/hooks/api_reference.py
exclude_docs: |
  hooks/

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - The environment: environment.md
  - Scenarios: scenarios.md
  - Controllers: controllers.md
  - Obstacles: obstacles.md
  - The paper:
      - Reproduced: paper.md
      - Where the paper and the computation disagree: disagreements.md
      - Corrections to the paper's claims: paper_findings.md
  - Training: training.md
  - ONNX policies: onnx.md
  - BenchMARL: benchmarl.md
  - Benchmark:
      - formation-bench: benchmark.md
      - Results: results.md
  - Speed: speed.md
  - Extending: extending.md
  - Development: development.md
  - API reference:
      - formation_env: api/formation_env.md
      - Shells: api/envs.md
      - Core and task: api/core.md
      - Benchmark: api/bench.md
      - baselines: api/baselines.md
      - agents: api/agents.md
