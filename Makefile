# cndsc — the README's commands. Every target sets up .venv/ first when needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PACKAGES := cndsc_core cndsc_analysis cndsc_runtime cndsc_plant cndsc_reference cndsc_controller cndsc_tools cndsc_bench
PACKAGE_SOURCES := $(shell find src -name build -prune -o -name '*.egg-info' -prune -o -type f \( -name '*.py' -o -name '*.xml' -o -name '*.yaml' -o -name '*.cfg' \) -print 2>/dev/null)
STAMP := $(VENV)/.installed

.PHONY: setup interfaces test test-fast demo bench lint clean

$(VENV)/.requirements: requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r requirements.txt
	touch $@

# pip builds a local path in place: the build/ and egg-info copies it leaves go at once, so the
# tree holds each module once.
BUILD_LEFTOVERS := $(addsuffix /build,$(addprefix src/,$(PACKAGES))) src/*/*.egg-info

$(STAMP): $(VENV)/.requirements $(PACKAGE_SOURCES)
	rm -rf $(BUILD_LEFTOVERS)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation \
		--force-reinstall $(addprefix ./src/,$(PACKAGES))
	rm -rf $(BUILD_LEFTOVERS)
	touch $@

# The ament_cmake package of service types, built by CMake with the Jazzy wheels and installed
# into .venv/ (the venv is the underlay: AMENT_PREFIX_PATH and CMAKE_PREFIX_PATH name it).
INTERFACES := src/cndsc_interfaces
INTERFACES_BUILD := $(VENV)/build/cndsc_interfaces
INTERFACES_STAMP := $(VENV)/.interfaces
INTERFACES_ENV := AMENT_PREFIX_PATH=$(abspath $(VENV)) CMAKE_PREFIX_PATH=$(abspath $(VENV))

$(INTERFACES_STAMP): $(VENV)/.requirements $(INTERFACES)/requirements-build.txt \
		$(INTERFACES)/CMakeLists.txt $(INTERFACES)/package.xml $(wildcard $(INTERFACES)/srv/*.srv)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r $(INTERFACES)/requirements-build.txt
	rm -rf $(INTERFACES_BUILD)
	$(INTERFACES_ENV) cmake -S $(INTERFACES) -B $(INTERFACES_BUILD) -DBUILD_TESTING=OFF \
		-DCMAKE_INSTALL_PREFIX=$(abspath $(VENV)) -DPython3_EXECUTABLE=$(abspath $(PY)) >/dev/null
	$(INTERFACES_ENV) cmake --build $(INTERFACES_BUILD) -j 2 >/dev/null
	$(INTERFACES_ENV) cmake --install $(INTERFACES_BUILD) >/dev/null
	touch $@

interfaces: $(INTERFACES_STAMP)

setup: $(STAMP) $(INTERFACES_STAMP)

# ruff over the tree; mypy over the packages mypy.ini lists; pylint's duplicate-code check
# (.pylintrc) over the packages' modules, the clone check of src/ (each package's setup.py is
# the ament_python template, alike by design, and is left out).
lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy
	$(VENV)/bin/pylint $(foreach p,$(PACKAGES),src/$(p)/$(p))

# Test processes side by side (pytest-xdist), one module to each at a time: a module's shared
# fixtures run once, and the graph tests' waits on DDS overlap; modules go out in the order
# tests/conftest.py sets (longest first). TEST_JOBS=0 runs in one process.
TEST_JOBS ?= 2
XDIST := $(if $(filter 0,$(TEST_JOBS)),,-n $(TEST_JOBS) --dist loadfile --no-loadscope-reorder)

# Every tier but perf: timing and latency assertions depend on the machine's load.
test: setup lint
	$(PY) -m pytest -q $(XDIST) -m 'not perf' tests

# Every test that starts no ROS process, builds nothing and waits on no cluster (core, node
# logic, bags, analysis).
test-fast: setup
	$(PY) -m pytest -q $(XDIST) -m 'not graph and not build and not slow and not perf' tests

demo: setup
	$(PY) scripts/ab_compare.py --example 1 --out runs/demo --overwrite

bench: setup
	$(PY) scripts/bench.py
	$(PY) -m pytest -q -m perf tests

clean:
	rm -rf $(VENV) runs ros_ws/build ros_ws/install ros_ws/log
