# The two commands of the README. Both create .venv and install the project into it when
# pyproject.toml is newer than the last install, so a fresh clone needs nothing else.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# A spinning OpenBLAS thread otherwise eats a core of this 2-core machine.
export OPENBLAS_NUM_THREADS := 1

.PHONY: run test bench clean

$(STAMP): pyproject.toml
	@echo "make: setting up $(VENV): rtt and its dependencies (a few minutes the first time)"
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/rtt run sensing --out runs/sensing --force

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/rtt plan-bench --all

clean:
	rm -rf $(VENV) runs .pytest_cache
