# The two set-up commands of the README: `make run` (the main job) and `make test` (every test,
# what CI runs). Beside them, `make test-fast` runs the unit lane (the tests marked neither
# `integration` nor `slow`: under 2 minutes on 2 cores) and `make test-integration` the rest;
# pyproject.toml defines the markers, docs/commands.md the lanes.
# Each creates .venv and installs the pinned dependencies on a fresh machine (torch first: the
# CPU wheel torch==2.13.0; an unpinned torch would pull a multi-GB CUDA build).
PY := .venv/bin/python

.PHONY: setup run test test-fast test-integration clean vulkan lerobot-venv ffmpeg-libs

.venv/.installed: requirements.txt pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $@

setup: .venv/.installed vulkan

# SAPIEN renders through Vulkan; without a GPU that is Mesa's lavapipe, and SAPIEN refuses Debian
# 12's (22.3: no descriptorBindingPartiallyBound). bookworm-backports has Mesa 25. Only as root on
# Debian 12 and only while the installed Mesa is older than 25; anywhere else, or when apt fails,
# this does nothing (SAPIEN then simulates without rendering; PyBullet, the default, renders).
# VULKAN_STRICT=1 (CI) makes a failed install an error.
VULKAN_STRICT ?= 0
vulkan:
	@if [ "$$(id -u)" = 0 ] && grep -qs '^VERSION_CODENAME=bookworm' /etc/os-release; then \
	  v=$$(dpkg-query -W -f='$${Version}' mesa-vulkan-drivers 2>/dev/null); \
	  if [ -z "$$v" ] || dpkg --compare-versions "$$v" lt 25; then \
	    uri=$$(sed -n 's/^URIs:[[:space:]]*//p' /etc/apt/sources.list.d/debian.sources 2>/dev/null | head -n1); \
	    key=$$(sed -n 's/^Signed-By:[[:space:]]*//p' /etc/apt/sources.list.d/debian.sources 2>/dev/null | head -n1); \
	    printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: %s\n' \
	      "$${uri:-http://deb.debian.org/debian}" "$${key:-/usr/share/keyrings/debian-archive-keyring.gpg}" \
	      > /etc/apt/sources.list.d/bookworm-backports.sources; \
	    echo "installing Mesa's Vulkan driver (lavapipe) from bookworm-backports for SAPIEN's renderer"; \
	    ( export DEBIAN_FRONTEND=noninteractive; apt-get update -qq && \
	      apt-get install -y -qq --no-install-recommends -t bookworm-backports mesa-vulkan-drivers >/dev/null && \
	      apt-get install -y -qq --no-install-recommends libvulkan1 >/dev/null ) || \
	    { echo "warning: could not install Mesa 25 (SAPIEN will simulate without rendering)"; \
	      [ "$(VULKAN_STRICT)" = 0 ]; }; \
	  fi; \
	fi

# The lerobot-dataset venv (tests/test_lerobot.py loads our LeRobot exports with lerobot-dataset's own
# loader there; it cannot share .venv: requirements-lerobot.txt says why). `make test` builds it,
# `make run` never needs it. Its video decoder (torchcodec) needs FFmpeg's shared libraries:
# Debian 12's, installed as root on bookworm when missing (elsewhere install FFmpeg 4-7 yourself).
LEROBOT_PY := .venv-lerobot/bin/python
.venv-lerobot/.installed: requirements-lerobot.txt
	python3 -m venv .venv-lerobot
	$(LEROBOT_PY) -m pip install --quiet --upgrade pip
	$(LEROBOT_PY) -m pip install --quiet torch==2.13.0
	$(LEROBOT_PY) -m pip install --quiet -r requirements-lerobot.txt
	touch $@

ffmpeg-libs:
	@if [ "$$(id -u)" = 0 ] && grep -qs '^VERSION_CODENAME=bookworm' /etc/os-release && \
	    ! ldconfig -p | grep -q 'libavcodec.so.59 '; then \
	  echo "installing FFmpeg 5.1's shared libraries (torchcodec, for the lerobot-dataset test)"; \
	  ( export DEBIAN_FRONTEND=noninteractive; apt-get update -qq && \
	    apt-get install -y -qq --no-install-recommends libavcodec59 libavformat59 libavutil57 libavdevice59 \
	      libavfilter8 libswscale6 libswresample4 >/dev/null ) || \
	  echo "warning: could not install FFmpeg's libraries (tests/test_lerobot.py's loader test will skip)"; \
	fi

lerobot-venv: .venv-lerobot/.installed ffmpeg-libs

# The main job: the Table 1 sweep at its smoke profile on local Ray (PyBullet, CPU), then its
# report (LaTeX, and PDF/PNG when pdflatex is installed). Bigger: PROFILE=cpu or PROFILE=paper.
PROFILE ?= smoke
run: setup
	RAY_AUTH_MODE=disabled $(PY) -m harness sweep sweeps/table1.yaml --profile $(PROFILE); \
	  status=$$?; $(PY) -m harness report runs/table1 --compare-paper; exit $$status

test: setup lerobot-venv
	$(PY) -m pytest -q

test-fast: setup
	$(PY) -m pytest -q -m "not integration and not slow"

test-integration: setup lerobot-venv
	$(PY) -m pytest -q -m "integration or slow"

clean:
	rm -rf .venv .venv-lerobot runs reports_out
