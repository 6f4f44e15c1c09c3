format: jb-book
root: intro
chapters:
  - file: chapter-2
  - file: chapter-3
  - file: chapter-4
  - file: chapter-5
  - file: findings
