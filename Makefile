# make run:  set up .venv (when missing or stale) and run the main job: the twelve strategies' view latency and
#            registration error on the real head trace shipped in data/head/ (under a minute).
# make test: the same set-up, then the whole test suite.
# make bench: every benchmark in bench/ (figures are recorded in bench/RESULTS.md).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.m2p-installed

.PHONY: run test setup bench clean

run: setup
	$(BIN)/vr-latency registration --trace data/head/mmsys18-user1-quaternion.txt

test: setup
	$(BIN)/python -m pytest

bench: setup
	for script in bench/*.py; do $(BIN)/python $$script || exit 1; done

setup: $(STAMP)

$(STAMP): pyproject.toml scripts/ensure-egl scripts/ensure-chromium
	scripts/ensure-egl
	scripts/ensure-chromium
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

clean:
	rm -rf $(VENV) *.egg-info
