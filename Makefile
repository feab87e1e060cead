# vprfuse — every target creates .venv when missing and installs from the pinned constraints file.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install test demo bench lint typecheck clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[dev,cnn,sweep]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	MPLBACKEND=Agg $(PY) -m pytest -q -n 2 --dist loadfile

demo: $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/vprfuse demo --out demo_out

bench: $(STAMP)
	MPLBACKEND=Agg $(PY) -m benchmarks.run_all

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(MAKE) typecheck

# mypy on the package as pip installs it: a fresh copy under build/typecheck (build/lib is cleared so that a
# module removed from the tree cannot linger in the copy)
typecheck: $(STAMP)
	rm -rf build/lib build/typecheck
	$(PY) -m pip install -q --no-deps --no-build-isolation --target build/typecheck .
	cd build/typecheck && $(CURDIR)/$(PY) -m mypy --config-file $(CURDIR)/pyproject.toml --cache-dir $(CURDIR)/.mypy_cache

clean:
	rm -rf $(VENV) demo_out .pytest_cache .mypy_cache build
