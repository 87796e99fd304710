"""Linear algebra: the compiled conjugate-gradient solve."""
