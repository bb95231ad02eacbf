# The two commands of the README: `make demo` and `make test`. Each sets everything up on a fresh
# machine (system library, virtualenv, package) and then runs.
PY_SYS ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LEARN_STAMP := $(VENV)/.installed-learn

.PHONY: demo scripted-demo test test-all setup learn system-deps bench lint

# The main job on the default task: 2 new put_dishes_away demos from its one source demo, with a
# rerun recording of the search (outputs/put_dishes_away/D0/<time>/; a few minutes on 2 cores).
demo: setup
	$(PY) -m momagen.search --task put_dishes_away --level D0 --num-demos 2 --max-attempts 6 --rerun

# The scripted drive-look-pick of the foundation (video + rerun recording in outputs/scripted_demo).
scripted-demo: setup
	$(PY) -m momagen.authoring.scripted_demo --out outputs/scripted_demo

test: setup learn lint
	$(PY) -m pytest -q

# Every test, including the long ones marked `slow`.
test-all: setup learn lint
	$(PY) -m pytest -q -m ""

lint: setup
	$(VENV)/bin/ruff check momagen tests tools benchmarks

bench: setup
	$(PY) benchmarks/bench_core.py

setup: system-deps $(STAMP)

# The `learn` extra (robomimic 0.3.0 and torch, ~5.7 GB, from the package registry) for the tests of
# momagen.learn, and the `ray` extra for the Ray executor's tests; `make demo` needs neither.
learn: setup $(LEARN_STAMP)

$(LEARN_STAMP): setup.cfg pyproject.toml
	$(PY) -m pip install -q -e ".[dev,learn,ray]"
	touch $(LEARN_STAMP)

# open3d needs libusb-1.0 at import time; a fresh Debian machine does not have it.
system-deps:
	@if ! ldconfig -p | grep -q libusb-1.0.so.0; then \
		echo "installing Debian package libusb-1.0-0 (needed by open3d)"; \
		apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	fi

$(STAMP): setup.cfg pyproject.toml
	@command -v $(PY_SYS) >/dev/null || { echo "momagen needs Python 3.11 ($(PY_SYS) not found)"; exit 1; }
	test -x $(PY) || $(PY_SYS) -m venv $(VENV)
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)
