"""Reading and writing: mesh files, grid formats."""
