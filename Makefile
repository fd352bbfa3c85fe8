# make demo: set everything up and run the SLAM 3D gaze experiment on the simulated lab (gazerig demo).
# make test: set everything up and run the tests (CI runs this through .ci/run).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
APT_PACKAGES := libusb-1.0-0 libopenni2-0 libopenni2-dev gcc libc6-dev
TEST_APT_PACKAGES := chromium-headless-shell opencv-doc
PYTEST_ARGS ?=
# pytest-xdist workers for make test (the fixed-port tests share one: tests/conftest.py)
TEST_WORKERS ?= auto

.PHONY: demo test bench system-deps test-system-deps setup clean

demo: setup
	$(BIN)/gazerig demo

# one BLAS / OpenMP thread a worker: a worker per core already fills the cores, and OpenBLAS's spinning
# threads contending with the other worker's cost a fifth of the run (tests/conftest.py does OpenCV's)
test: setup test-system-deps
	OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup $(PYTEST_ARGS)

bench: setup
	$(BIN)/python benchmarks/clock_sync.py
	$(BIN)/python benchmarks/record_throughput.py
	$(BIN)/python benchmarks/simulate_speed.py
	$(BIN)/python benchmarks/render_speed.py
	$(BIN)/python benchmarks/tobii_live.py
	$(BIN)/python benchmarks/natnet_parse.py
	$(BIN)/python benchmarks/camera_ingest.py
	$(BIN)/python benchmarks/vio_euroc.py
	$(BIN)/python benchmarks/vio_sim.py
	$(BIN)/python benchmarks/gaze_refine.py
	$(BIN)/python benchmarks/hmgt_comparison.py
	$(BIN)/python benchmarks/pupil_detect.py
	$(BIN)/python benchmarks/webcam_screen.py
	$(BIN)/python benchmarks/hri_detection.py
	$(BIN)/python benchmarks/bayes_hri.py

setup: system-deps $(VENV)/.installed

# Debian packages the Python wheels need at run time (open3d loads libusb; the OpenNI2 bindings
# load libOpenNI2; the Optotrak twin compiles its OAPI stand-in library with gcc). Installed when running as root, otherwise the exact command is printed.
system-deps:
	@$(call apt_install,$(APT_PACKAGES))

# and what only the tests need: a headless Chromium runs the screen calibration page (tests/drivers/screen_page);
# opencv-doc's sample photos hold real faces turned to either side (tests/estimate/hri/test_detection.py)
test-system-deps:
	@$(call apt_install,$(TEST_APT_PACKAGES))

define apt_install
command -v dpkg >/dev/null 2>&1 || { echo "not a Debian system: install $(1) or their equivalents yourself"; exit 0; }; \
missing=""; for p in $(1); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
if [ -n "$$missing" ]; then \
  if [ "$$(id -u)" = 0 ]; then \
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
  else \
    echo "gazerig needs these Debian packages:$$missing"; \
    echo "install them with: sudo apt-get install -y$$missing"; exit 1; \
  fi; \
fi
endef

$(VENV)/.installed: pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || \
	  { echo "gazerig needs Python 3.11 or newer; $(PYTHON) is $$($(PYTHON) --version 2>&1). Run: make PYTHON=python3.11 ..."; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || \
	  { echo "cannot create a virtual environment: on Debian install python3-venv (apt-get install -y python3-venv)"; exit 1; }
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	# the public Tobii Glasses 2 client, for a fidelity test of the emulator; its pinned OpenCV is
	# only for its video example (and does not exist for Python 3.11), so without dependencies
	$(BIN)/python -m pip install --quiet --no-deps 'tobiiglassesctrl==2.4.3'
	touch $@

clean:
	rm -rf $(VENV) *.egg-info demo.mcap
