# Jupyter Book 1.x configuration (Sphinx-based; builds offline).
title: "patrolbook: explainable DDPG patrol-speed control, rebuilt"
author: patrolbook authors
copyright: "2026"
exclude_patterns: [_build, "**.ipynb_checkpoints", sanitize.cfg]
# Build only the pages listed in _toc.yml; anything else in book/ is ignored, not warned about.
only_build_toc_files: true

execute:
  # Chapters are executed by `make execute` (in the pinned environment) and committed with
  # their outputs. The book build never runs them: 1.x's default 30 s timeout would not
  # suffice, and the outputs would no longer be the ones `make test` checks.
  execute_notebooks: "off"

parse:
  myst_enable_extensions:
    - dollarmath
    - amsmath
    - colon_fence

bibtex_bibfiles:
  - references.bib

sphinx:
  config:
    # Jupyter Book's extensions, less sphinx_thebe, plus sphinx-mathjax-offline:
    # - MathJax 3 (3.2.2, with its fonts) is served with the book from _static/mathjax,
    #   so equations render without a network; Sphinx's default mathjax_path is a CDN.
    # - sphinx_thebe runs code cells live on a remote Binder kernel (disabled here:
    #   launch_buttons.thebe is false), yet it still writes an unpkg.com URL into every
    #   page, twice, and the second copy is a JavaScript error.
    # This list replaces Jupyter Book's default one, so it also names sphinxcontrib.bibtex
    # (for bibtex_bibfiles); Jupyter Book still appends its LaTeX and numbering extensions.
    extensions:
      - sphinx_togglebutton
      - sphinx_copybutton
      - myst_nb
      - jupyter_book
      - sphinx_comments
      - sphinx_external_toc
      - sphinx.ext.intersphinx
      - sphinx_design
      - sphinx_book_theme
      - sphinx-mathjax-offline
      - sphinxcontrib.bibtex
    mathjax_path: mathjax/tex-chtml.js
    bibtex_reference_style: author_year
    bibtex_default_style: plain
    myst_heading_anchors: 3
    # One stderr/stdout block per cell in the HTML (a tqdm bar's \r updates collapse to
    # its final state) instead of one block per stream message.
    nb_merge_streams: true
    html_show_copyright: true

latex:
  latex_documents:
    targetname: patrolbook.tex

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  use_multitoc_numbering: true
  comments:
    hypothesis: false
    utterances: false
  announcement: ""

launch_buttons:
  notebook_interface: classic
  binderhub_url: ""
  jupyterhub_url: ""
  thebe: false
  colab_url: ""
