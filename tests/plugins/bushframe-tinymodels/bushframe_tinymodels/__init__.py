"""A tiny third-party package of bushframe model files (packaging tests)."""
