"""The example data set, installed as the data package ``bushframe.example_data``."""
