# Everything runs in the project venv (.venv); nothing touches the system Python.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow bench report-screenshot clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dexsim demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

bench: $(STAMP)
	for b in pf sim bandits scale db; do $(BIN)/python -m experiments.bench.$$b || exit 1; done

# A screenshot of a run's report as a browser shows it (default: the demo's), with Debian's
# Chromium, installed here if it is missing: RUN=results/NAME make report-screenshot
RUN ?= results/demo
report-screenshot: $(STAMP)
	command -v chromium >/dev/null || { apt-get update -qq && apt-get install -y -qq chromium; } || \
		{ echo "install Debian's chromium package (as root: apt-get install chromium)"; exit 1; }
	$(BIN)/python -m experiments.report.browser $(RUN)

clean:
	rm -rf $(VENV) results .pytest_cache
