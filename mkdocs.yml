site_name: granjam
site_description: Jamming of bidisperse frictionless granular packings — a Numba DEM engine, packing analysis and a Dask/Zarr sweep service
repo_name: granjam
docs_dir: docs
site_dir: site
strict: true
# the generator of the reference pages lives beside them; it is not a page
exclude_docs: |
  gen_reference.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.arithmatex:
      generic: true
  # docs/changelog.md includes CHANGELOG.md of the repository root; a missing file fails the build
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            docstring_section_style: table
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            heading_level: 2
            members_order: source
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Writing a spec: guide/spec.md
      - Running and resuming: guide/running.md
      - Cost estimate and X_S refinement: guide/cost.md
      - Protocols: guide/protocols.md
      - Querying a store: guide/querying.md
      - The report: guide/report.md
      - Export and external packings: guide/export.md
      - Clusters: guide/clusters.md
  - Reference:
      - Spec fields: reference/spec-fields.md
      - Commands: reference/cli.md
      - Store schema: reference/store-schema.md
      - Python API: reference/api.md
      - Design: design.md
  - Studies:
      - studies/index.md
      - The jamming diagram: studies/jamming-diagram.md
      - The second line at δ = 0.15: studies/second-line-d015.md
      - Speed against error: studies/speed-vs-error.md
      - Engine performance against LAMMPS: studies/engine-performance.md
      - The paper's jamming densities: studies/paper-densities.md
      - Cost calibration: studies/cost-calibration.md
      - Path dependence and the FIRE tolerance: studies/path-dependence.md
      - Where the second line ends: studies/second-line-onset.md
  - Changelog: changelog.md
