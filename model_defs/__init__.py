"""The paper's six model files (I ... IV-2), installed as the data package ``bushframe.model_defs``."""
