# The two set-up commands of the README: `make run` (the main job) and `make test`.
# Both create .venv and install the pinned dependencies on a fresh machine (torch first: the
# CPU wheel torch==2.13.0; an unpinned torch would pull a multi-GB CUDA build).
PY := .venv/bin/python
TASKS := open_jar open_drawer put_item_in_drawer hand_over_item
EPISODES ?= 10

.PHONY: setup run test clean

.venv/.installed: requirements.txt pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $@

setup: .venv/.installed

# The main job (for now, until the Table 1 sweep lands): the scripted expert and the noop runner
# on every task, then the paper's tables as LaTeX.
run: setup
	@for t in $(TASKS); do \
	  $(PY) -m harness eval --task $$t --method expert --episodes $(EPISODES) | tail -1; \
	  $(PY) -m harness eval --task $$t --method noop --episodes $(EPISODES) | tail -1; \
	done
	$(PY) -m harness report --paper --out runs/report_paper

test: setup
	$(PY) -m pytest -q

clean:
	rm -rf .venv runs reports_out
