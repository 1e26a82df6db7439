import sys

from harness.kernels import pin

pin()          # one CPU kernel level on every machine, before anything loads torch (harness/kernels.py)

from harness.cli import main  # noqa: E402

sys.exit(main())
