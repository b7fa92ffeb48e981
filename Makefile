VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/lift demo

# Idle OpenMP threads yield the core instead of spinning (robust on a shared machine).
test: $(STAMP)
	OMP_WAIT_POLICY=PASSIVE $(PY) -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/lift bench operator
	$(VENV)/bin/lift bench fista
	$(VENV)/bin/lift bench data

clean:
	rm -rf $(VENV) outputs multirun
