"""``python -m bushframe`` runs the command line."""
from .cli import main

main()
