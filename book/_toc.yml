format: jb-book
root: intro
chapters:
  - file: report
  - file: reasons   # written by pipeline/book.py: each deviation reason once
  - file: chapter-1
  - file: chapter-2
  - file: chapter-3
  - file: chapter-4
  - file: chapter-5
  - file: chapter-6
  - file: appendix-a
  - file: appendix-b
  - file: appendix-c
  - file: guide
  - file: notebooks/index
    sections:
      - file: notebooks/modes
      - file: notebooks/energy-grid
      - file: notebooks/identify-fit-tune
      - file: notebooks/recorded-run
  - file: api/index   # pipeline/api_pages.py adds one page per public module as its sections
  - file: findings
