# Two entry points: `make demo` and `make test`. Each builds the environment from nothing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint clean system pretrained

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# open3d needs Debian's libusb, and the review page's browser tests Debian's chromium (Playwright
# never downloads one). Each is installed only where it is missing, after one apt-get update
# (we are root on these machines).
system:
	@missing=""; \
	ldconfig -p | grep -q libusb-1.0.so.0 || missing="$$missing libusb-1.0-0"; \
	command -v chromium >/dev/null 2>&1 || missing="$$missing chromium"; \
	if [ -n "$$missing" ]; then \
		(apt-get update -qq && apt-get install -y -qq $$missing) || \
		{ echo "error: autolabel needs Debian's$$missing: apt-get install -y$$missing" >&2; exit 1; }; \
	fi

# torch first, pinned to the CPU wheel on disk, so nothing below can pull a CUDA build.
$(STAMP): $(BIN)/python pyproject.toml | system
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/autolabel demo --root data/demo

# PYTEST_ARGS: extra pytest options (.ci/run passes --require-shared-data where ../shared exists).
test: $(STAMP)
	$(BIN)/pytest $(PYTEST_ARGS)

# The tracker that ships in autolabel/pretrained/ (about 85 minutes on one thread; commit the file).
pretrained: $(STAMP)
	OMP_NUM_THREADS=1 $(BIN)/autolabel pretrain --out autolabel/pretrained/m2track_cpu_wide.pt --threads 1

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) data/demo
