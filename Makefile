# phenorig: `make demo`, `make test`, `make bench`. Each creates .venv first if missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
PIP    := $(BIN)/python -m pip install --quiet --disable-pip-version-check

.PHONY: install demo test bench clean system-deps gi-bindings

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "phenorig needs Python 3.11 or newer; set PYTHON=python3.11")'
	$(PYTHON) -m venv $(VENV)

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(PIP) -e '.[all]'
	@touch $@

$(VENV)/.installed-test: pyproject.toml $(VENV)/.installed
	$(PIP) -e '.[all,test]'
	@touch $@

install: $(VENV)/.installed

demo: install
	$(BIN)/phenorig demo --out demo-out

test: $(VENV)/.installed-test system-deps gi-bindings
	$(BIN)/python -m pytest

# As root: the Debian packages the camera tests need (Aravis's fake GigE Vision camera, the
# GObject introspection build files) and a second loopback address; otherwise it says what it skipped.
system-deps:
	@bash .ci/system-deps.sh

# Aravis's Python bindings: PyGObject, built in the venv against Debian's girepository.
gi-bindings: $(VENV)/.installed system-deps
	@if $(BIN)/python -c 'import gi' 2>/dev/null; then :; \
	elif pkg-config --exists gobject-introspection-1.0 cairo 2>/dev/null; then $(PIP) 'PyGObject<3.51'; \
	else echo "note: PyGObject not installed (needs libgirepository1.0-dev libcairo2-dev pkg-config; as root: bash .ci/system-deps.sh); the Aravis camera tests will skip"; fi

bench: $(VENV)/.installed-test
	$(BIN)/python -m tests.bench --out bench-out/results.json

clean:
	rm -rf demo-out bench-out .pytest_cache
