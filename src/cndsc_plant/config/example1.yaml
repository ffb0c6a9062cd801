# Paper example 1 (Section VI): plant of the table in docs/design/equations.md, x(0) = 0.
plant:
  ros__parameters:
    example: 1
    x0: [0.0, 0.0, 0.0]
    substeps: 1
