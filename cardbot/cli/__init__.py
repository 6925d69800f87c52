"""The Typer command-line interface. Modules here parse, call and render; the work lives elsewhere."""
