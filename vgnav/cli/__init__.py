"""Command-line interface: thin wrappers over library functions (the library never imports this)."""
