# Two commands: `make demo` (the main job on the embedded simulated data) and `make test`.
# Each creates .venv and installs the project when missing (uv, for its parallel downloads:
# about 3 min instead of pip's 7 for torch, lerobot and open3d). --compile-bytecode writes the
# packages' .pyc files at install (about 50 s): where PYTHONDONTWRITEBYTECODE is set, as on this
# project's machines, every Python process would otherwise compile torch, lerobot and open3d
# from source again, 3-5 s per process (each CLI call, test subprocess and worker).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Ouster packet decoding (conversion/ouster.py). Not a package dependency: every ouster-sdk
# release for numpy 2 (0.15 - 1.0.1) pins rosbags==0.9.23 (this project needs rosbags 0.11) and the packages of
# its CLI and viewer; its decoding needs only numpy and rosbags, so it is installed without them.
OUSTER_SDK := ouster-sdk==1.0.1

.PHONY: demo reproduce reproduce-evidence test test-slow lint format bench system-deps clean

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory system-deps
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip uv
	$(BIN)/uv pip install --python $(BIN)/python --no-cache --compile-bytecode -e '.[dev,open3d]'
	$(BIN)/uv pip install --python $(BIN)/python --no-cache --compile-bytecode --no-deps '$(OUSTER_SDK)'
	touch $(STAMP)

# open3d needs the system library libusb-1.0-0 (Debian); installed when missing and root.
system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null; \
	  else echo "warning: libusb-1.0-0 missing (needed by open3d): apt-get install libusb-1.0-0"; fi; \
	fi

demo: $(STAMP)
	$(BIN)/forestdata demo --out demo-output

# the paper's two experiments at the issue's sizes (hours; resumable) -> docs/results.md
reproduce: $(STAMP)
	$(BIN)/forestdata reproduce reproduce-output --scale paper --results docs/results.md

# the verdicts with intervals on test seeds, 2 training seeds (about 101 min on 2 cores, then the
# faithful preset 113 min and each addition alone 4-7 min; resumable)
reproduce-evidence: $(STAMP)
	$(BIN)/forestdata reproduce reproduce-evidence --scale evidence --results docs/results.md

lint: $(STAMP)
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# one pytest worker per logical core; a test file's tests stay on one worker (module fixtures)
test: $(STAMP) lint
	$(BIN)/pytest -q -n logical --dist loadfile

test-slow: $(STAMP)
	$(BIN)/pytest -q -m slow

clean:
	rm -rf demo-output build dist *.egg-info
