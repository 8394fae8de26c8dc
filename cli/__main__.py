"""`python -m shine_cli`: the same as the `shine` command."""
from shine_cli import main

raise SystemExit(main())
