"""``python -m vibroelasto`` runs the command line."""
from vibroelasto.cli import main

raise SystemExit(main())
