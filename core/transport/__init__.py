"""Form factors, the hierarchy, the ray transport and the solve."""
