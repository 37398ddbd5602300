"""Example scripts for the gymnasium environments (run them as modules or files)."""
