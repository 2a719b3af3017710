# Set-up and everyday targets. Every target bootstraps .venv on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
GL_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri
HAS_GL := $(PYTHON) -c "import ctypes.util, sys; sys.exit(not (ctypes.util.find_library('EGL') or ctypes.util.find_library('OSMesa')))"

.PHONY: demo demo-no-render test bench lint docs clean gl gl-if-root

CORE_SOURCES := $(wildcard cpp/CMakeLists.txt cpp/*/*.cpp cpp/*/*.hpp cpp/include/vvstrack/*.hpp)

# pip compiles the C++ core (cpp/) with scikit-build-core; a change to it reinstalls.
$(STAMP): pyproject.toml $(CORE_SOURCES)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[demo,test,dev,ros]'
	touch $(STAMP)

# Software OpenGL for MuJoCo's renderer: installed when run as root, else one clear message.
gl:
	@$(HAS_GL) || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing software OpenGL ($(GL_PACKAGES))"; \
	    DEBIAN_FRONTEND=noninteractive apt-get update -qq && apt-get install -y -qq $(GL_PACKAGES) >/dev/null; \
	  else \
	    echo "make demo: rendering needs software OpenGL: sudo apt-get install $(GL_PACKAGES)" \
	         "(or run 'make demo-no-render')"; exit 1; \
	  fi; }

# For the tests: install when root; if that fails the rendered tests skip, saying why.
gl-if-root:
	@if [ "$$(id -u)" = 0 ]; then $(MAKE) --no-print-directory gl || echo "make test: no software OpenGL, the rendered tests will skip"; fi

demo: $(STAMP) gl
	$(BIN)/vvstrack demo

demo-no-render: $(STAMP)
	$(BIN)/vvstrack demo --no-render

test: $(STAMP) gl-if-root
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/estimator.py
	$(BIN)/python bench/detector.py
	$(BIN)/python bench/tracker.py
	$(BIN)/python bench/ros_node.py
	$(BIN)/python bench/design_calibrate.py
	$(BIN)/python bench/naming.py
	$(BIN)/python bench/occlusion.py
	$(BIN)/python bench/loaded.py
	$(BIN)/python bench/honesty.py --declare
	$(BIN)/python bench/calibrate_honesty.py --seeds 8

# The documentation site (mkdocs, Material theme) into site/; strict: a broken link or a warning fails.
# The command-line reference is generated from vvstrack.cli's parsers by docs/hooks/cli_reference.py.
docs: $(STAMP)
	$(BIN)/mkdocs build --strict --quiet

lint: $(STAMP)
	$(BIN)/ruff check src tests bench examples
	$(BIN)/ruff format --check src tests bench examples

clean:
	rm -rf $(VENV) vvstrack-demo .pytest_cache .ruff_cache site
