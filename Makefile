# wiros: two-command setup on a fresh Debian 12 machine with Python 3.11:  make setup && make test
# Every step is idempotent; stamps live in the venv, so deleting .venv resets everything.

PYTHON   ?= python3.11
VENV     ?= .venv
STAMPS   := $(VENV)/.wiros-stamps
MSG_PKG  := msgs/rf_msgs
MSG_SRCS := $(shell find $(MSG_PKG) -type f -not -name '*~' 2>/dev/null)

.PHONY: setup sysdeps venv deps msgs ament sshd chromium test test-under-load lint typecheck demo clean-stamps
.DEFAULT_GOAL := setup
# the steps build on each other (sysdeps before the venv, deps before msgs); keep them in order under -j
.NOTPARALLEL:

setup: sysdeps deps msgs ament sshd chromium

# venv support, Python headers, g++ and cmake (apt-get when root and something is missing)
sysdeps:
	@tools/sysdeps.sh $(PYTHON) $(VENV)

venv: $(VENV)/bin/python
$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	@touch $(VENV)/COLCON_IGNORE   # a colcon build in the repo must not crawl the venv's ROS packages

deps: $(STAMPS)/deps
$(STAMPS)/deps: requirements.txt pyproject.toml | $(VENV)/bin/python
	$(VENV)/bin/python -m pip install -r requirements.txt
	$(VENV)/bin/python -m pip install -e . --no-deps
	@mkdir -p $(STAMPS) && touch $@

msgs: $(STAMPS)/msgs
$(STAMPS)/msgs: $(MSG_SRCS) tools/build_msgs.sh requirements.txt | $(STAMPS)/deps
	VENV=$(abspath $(VENV)) tools/build_msgs.sh $(MSG_PKG) $(VENV)
	@mkdir -p $(STAMPS) && touch $@

ament: $(STAMPS)/ament
$(STAMPS)/ament: tools/register_ament.py pyproject.toml | $(STAMPS)/deps
	$(VENV)/bin/python tools/register_ament.py --prefix $(VENV)
	@mkdir -p $(STAMPS) && touch $@

# openssh-server is only needed by the ssh tests (a real sshd on loopback); they skip without it.
sshd:
	@if [ -x /usr/sbin/sshd ]; then \
	    echo "sshd: /usr/sbin/sshd present"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y openssh-server; \
	else \
	    echo "sshd: /usr/sbin/sshd missing and not root (or no apt-get); skipping, ssh tests will skip"; \
	fi

# chromium is only needed by the browser test of `wiros view` (tests/test_view.py); it skips without it.
chromium:
	@if command -v chromium >/dev/null; then \
	    echo "chromium: $$(command -v chromium) present"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium; \
	else \
	    echo "chromium: missing and not root (or no apt-get); skipping, the browser test of wiros view will skip"; \
	fi

test: setup lint typecheck
	WIROS_SETUP_DONE=$$(date +%s) VENV=$(abspath $(VENV)) tools/run_tests.sh $(PYTEST_ARGS)

# the suite three times in a row while a CPU hog holds one core (issue #19); logs in out/test-under-load/
test-under-load: setup lint
	WIROS_SETUP_DONE=$$(date +%s) VENV=$(abspath $(VENV)) tools/test_under_load.sh 3 $(PYTEST_ARGS)

# ruff, configured in pyproject.toml ([tool.ruff]); a finding fails `make test`
lint: deps
	$(VENV)/bin/ruff check .

# mypy, configured in pyproject.toml ([tool.mypy]: wiros and the three apps); a finding fails `make test`
typecheck: deps
	$(VENV)/bin/mypy

# The main demo: set up (idempotent), then the live end-to-end run on loopback -> out/slam/report.html.
# DEMO_ARGS, e.g. `make demo DEMO_ARGS="--quick"` or `DEMO_ARGS="office --duration 30"` (scenarios: wiros/config/demo_*.yaml).
DEMO_ARGS ?=
demo: setup
	$(VENV)/bin/wiros demo --out out $(DEMO_ARGS)

clean-stamps:
	rm -rf $(STAMPS)
