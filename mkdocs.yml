site_name: torchfield
site_description: Differentiable neural fields for PyTorch, with plants and trainers for neural-field control
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/readme_index.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
extra_javascript:
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/_hooks/sphinx_markup.py:SphinxMarkup
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            heading_level: 2
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - A field as a layer: tutorial.md
  - Guide:
      - The field library: library.md
      - Plants and environments: plants.md
      - "Pendulum-v1: a field controller": pendulum.md
      - Training: training.md
      - Distributed evaluation on Ray: distributed.md
      - TensorBoard: tensorboard.md
      - EvoTorch: evotorch.md
      - Dynamic field theory: dft.md
      - Explorer in the browser: explore.md
  - Thesis chapters:
      - "Chapter 3: the cart-pole": cartpole.md
      - "PPO beside the field controllers": cartpole/ppo.md
      - "Chapter 4: the walker": walker.md
  - Results:
      - What the tests establish: tests.md
      - Performance: performance.md
  - API reference:
      - torchfield: api/torchfield.md
      - plants: api/plants.md
      - train: api/train.md
  - Layout: layout.md
