format: jb-book
root: intro
chapters:
  - file: chapter-2
  - file: chapter-3
