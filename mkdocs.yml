# The batlab documentation site: `mkdocs serve` to read it locally, `mkdocs build --strict` in CI (tests/test_docs.py).
site_name: batlab
site_description: Environmental-state attacks and the BAT defense for cooperative Overcooked agents
docs_dir: docs
site_dir: site

theme:
  name: material
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      primary: indigo
      toggle:
        icon: material/weather-night
        name: Switch to dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      primary: indigo
      toggle:
        icon: material/weather-sunny
        name: Switch to light mode
  features:
    - navigation.sections
    - navigation.top
    - navigation.tracking
    - navigation.indexes
    - toc.follow
    - search.highlight
    - content.code.copy

nav:
  - Home: index.md
  - Guide:
      - Simulator: simulator.md
      - Agents and training: agents.md
      - Attack: attack.md
      - Budget curves: budget-curves.md
      - Defenses: defense.md
      - Experiment grid: experiments.md
      - Bring your own agent: byo-agent.md
      - "Demonstrating a failure in five minutes": demo.md
      - Dashboard: dashboard.md
      - Play it yourself: play.md
      - "Take it away: videos and failure cards": takeaway.md
      - Command line: cli.md
  - Results:
      - results.md
      - Attack results (Figure 4): results/attack.md
      - The strongest attack: results/strongest.md
      - "True drop against J and J_exact": results/true-drop.md
      - Defense results (Table I): results/defense.md
      - "What BAT's parts buy (ablation)": results/bat-ablation.md
      - "A competent agent in minutes": results/time-to-agent.md
      - "RADIAL-PPO: how the runs trained": results/radial-course.md
      - "Unchanged results (regression check)": results/unchanged.md
      - "Grid laptop":
          - results/laptop/README.md
          - Attack results: results/laptop/attack.md
          - Defense results: results/laptop/defense.md
      - Shipped agents and their runs: checkpoints.md
  - Performance: performance.md
  - Reliability and security: reliability.md
  - Development: development.md

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.superfences
  # docs/checkpoints.md includes checkpoints/README.md (the run histories live next to the weights).
  - pymdownx.snippets:
      base_path: !relative $config_dir
      check_paths: true

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
