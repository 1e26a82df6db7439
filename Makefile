# The two set-up commands of the README: `make run` (the main job) and `make test`.
# Both create .venv and install the pinned dependencies on a fresh machine (torch first: the
# CPU wheel torch==2.13.0; an unpinned torch would pull a multi-GB CUDA build).
PY := .venv/bin/python

.PHONY: setup run test clean

.venv/.installed: requirements.txt pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $@

setup: .venv/.installed

# The main job: the Table 1 sweep at its smoke profile on local Ray (PyBullet, CPU), then its
# report (LaTeX, and PDF/PNG when pdflatex is installed). Bigger: PROFILE=cpu or PROFILE=paper.
PROFILE ?= smoke
run: setup
	RAY_AUTH_MODE=disabled $(PY) -m harness sweep sweeps/table1.yaml --profile $(PROFILE); \
	  status=$$?; $(PY) -m harness report runs/table1 --compare-paper; exit $$status

test: setup
	$(PY) -m pytest -q

clean:
	rm -rf .venv runs reports_out
