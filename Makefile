# Quick start (from a clean clone):  make demo   |   make test
PY ?= python3
STAMP := .venv-stamp

.PHONY: demo test deps sysdeps fmu bench lint clean

# Python packages (editable install of the project with its test extra).
$(STAMP): pyproject.toml
	$(PY) -m pip install --quiet --disable-pip-version-check -e ".[test]"
	@touch $(STAMP)

deps: $(STAMP)

# Debian packages the tests use: mbpoll, socat, libmodbus (interop), chromium (the reports
# rendered in a real browser). Needs root or sudo.
sysdeps:
	@if ! command -v mbpoll >/dev/null || ! command -v socat >/dev/null || [ ! -e /usr/include/modbus/modbus.h ] \
	    || ! command -v chromium >/dev/null; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq mbpoll socat libmodbus-dev gcc chromium >/dev/null; \
	fi

fmu: deps
	$(PY) -m hil fmu build --out build/fmu

demo: deps
	$(PY) -m hil demo --out out/demo

test: deps sysdeps
	$(PY) -m pytest -q

bench: deps
	$(PY) -m benchmarks

lint: deps
	$(PY) -m ruff check .

clean:
	rm -rf build out $(STAMP) .pytest_cache
