# Two commands: `make demo` and `make test`. Each sets up what is missing, then runs.
# A second run skips what is done: the venv install is keyed on a stamp newer than its inputs.

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.limrsf-installed
# Debian packages the project needs: open3d (libusb, GL, OpenMP); Aravis 0.8 for GigE/USB3 Vision cameras with
# the GObject typelibs PyGObject loads; the compiler and headers PyGObject/pycairo build from (pip, from source);
# mrcal's command-line tools for the mrcal intrinsics backend; Chromium for the WebXR viewer's browser test (driven
# by Playwright, no browser download) and openssl for its HTTPS test certificate.
DEB_PACKAGES := libusb-1.0-0 libgl1 libgomp1 libglib2.0-0 \
	gir1.2-aravis-0.8 gir1.2-glib-2.0 libgirepository-1.0-1 libcairo2 libcairo-gobject2 \
	gcc libc6-dev pkg-config libgirepository1.0-dev libcairo2-dev \
	mrcal python3-mrcal chromium openssl

.PHONY: demo test setup system-deps clean bench

demo: setup
	$(PY) -m limrsf demo

# One worker per core, a test file per worker (module fixtures are made once).
test: setup
	$(PY) -m pytest -q -n auto --dist loadfile

setup: system-deps $(STAMP)

system-deps:
	@missing=$$(for p in $(DEB_PACKAGES); do dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
		echo "installing Debian packages:$$missing"; \
		if [ "$$(id -u)" -ne 0 ]; then echo "error: need root to apt-get install$$missing" >&2; exit 2; fi; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing >/dev/null; \
	fi

$(PY):
	$(PYTHON) -m venv $(VENV)

# requirements.lock is the whole environment (pip freeze), so it is installed as it is, without resolving
# dependencies again (which also keeps out pip's warning that typer has no extra 'all', named by kiss-icp's
# metadata); `pip check` then says if the lock misses a dependency. Its output only on a problem.
$(STAMP): $(PY) requirements.lock pyproject.toml
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-deps -r requirements.lock
	@problems=$$($(PY) -m pip check) || { echo "$$problems" >&2; exit 1; }
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

bench: setup
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) out build dist *.egg-info
