"""``python -m reports ...``: the report command without the harness CLI."""
import sys

from .cli import main

sys.exit(main())
