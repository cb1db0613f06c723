"""Model files found by name through the ``bushframe.models`` entry point."""
