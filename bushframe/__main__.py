"""``python -m bushframe`` runs the command line (as the ``bushframe`` console script does)."""
from .launch import main

main()
