"""How long the suite waits on a subprocess, stated once.

The suite shares its 2 cores with whatever else the machine runs (a sweep beside CI, say), and
its subprocesses then start stages, train and record slower. Every wait below exits as soon as
its state is reached, so these bounds only decide when a stuck subprocess counts as a failure;
they cost nothing on an idle machine.
"""
SUBPROCESS_WAIT_S = 600     # a loop waiting for a subprocess to reach a state (a record, a file, a status)
SWEEP_TIMEOUT_S = 900       # one whole test sweep run to the end with subprocess.run
