# Jupyter Book 1.x configuration. `make book` assembles these sources with the
# pipeline's figures and tables in build/book-src and builds HTML into build/book.
title: "tmd-repro: maximal energy dissipation in an active TMD"
author: "tmd-repro, reproducing G. van Hattum (TU/e, 2020)"
copyright: "2026"
only_build_toc_files: true

# The notebooks (book/notebooks) run at every build whose sources changed, with a cache
# (pipeline/book.py puts it in build/.jupyter_cache/<hash of tmd/ and the run files the
# notebooks open>, outside the rebuilt sources); a cell that raises fails the build.
execute:
  execute_notebooks: cache
  timeout: 300
  allow_errors: false

html:
  use_issues_button: false
  use_repository_button: false
  use_edit_page_button: false
  use_download_button: true
  home_page_in_navbar: true

latex:
  latex_engine: xelatex   # Unicode in the tables (1.62×10⁻⁶, θ1) with the FreeFont fonts

launch_buttons:
  notebook_interface: ""
  binderhub_url: ""
  thebe: false

parse:
  myst_enable_extensions:
    - amsmath
    - dollarmath
    - colon_fence
    - deflist

sphinx:
  extra_extensions:
    - sphinx-mathjax-offline   # MathJax 3 bundled: math renders without network
  config:
    html_show_sourcelink: false
    html_static_path: ["_static"]
    html_css_files: ["tables.css"]
    numfig: false   # figures carry the thesis's numbers ("Fig. 3.9."), not Sphinx's
    suppress_warnings: ["myst.header"]
    nb_execution_raise_on_error: true
