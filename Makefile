# Every target sets itself up: .venv is created and the pinned stack installed when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.installed-docs
TARGET ?= E2
ARGS ?=
RESUME ?=

.PHONY: setup test docs train bench figures solutions clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade "pip>=24"
	$(BIN)/pip install --quiet --no-compile -c constraints.txt -e ".[dev]"
	@# the stack's bytecode (11,600 of its 15,700 files), on every core where pip would compile it in one
	@# process; passed over: the libraries' own tests and what no command imports (Ray's RLlib, Serve and
	@# LLM parts, TorchRL's example scripts), and the few files that are not Python for this interpreter
	$(BIN)/python -m compileall -q -j 0 -x '/(tests?|rllib|sota-implementations)/|/ray/(serve|llm)/' \
		"$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')" > /dev/null || true
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist worksteal

$(DOCS_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -c constraints.txt -e ".[docs]"
	touch $(DOCS_STAMP)

# The API reference from the docstrings (Sphinx), in docs/_build/html; a warning fails the build.
docs: $(DOCS_STAMP)
	$(BIN)/python -m sphinx -E -W --keep-going -q -b html docs/api docs/_build/html

train: $(STAMP)
	$(BIN)/ks-torchrl train recipe=$(TARGET) $(if $(RESUME),resume=$(RESUME)) $(ARGS)

bench: $(STAMP)
	$(BIN)/ks-torchrl bench all $(ARGS)

figures: $(STAMP)
	$(BIN)/ks-torchrl figures target=$(TARGET) $(ARGS)

solutions: $(STAMP)
	$(BIN)/ks-torchrl solutions --regenerate

clean:
	rm -rf $(VENV) .pytest_cache
