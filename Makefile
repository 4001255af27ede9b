# Quick start (from a clean clone):  make demo   |   make test
PY ?= python3
STAMP := .venv-stamp

.PHONY: demo test deps sysdeps fmu bench lint clean mutate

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

# The fast mutation scope first (scaling, PLC logic, the emulated PLC's range check: an unexplained
# surviving mutant fails the run), then the tests, whose summary closes the output.
test: deps sysdeps
	$(PY) -m benchmarks.mutation --scope fast --check
	$(PY) -m pytest -q

# Mutation testing of the full scope -> benchmarks/MUTATION.md (docs/mutation.md).
mutate: deps
	$(PY) -m benchmarks.mutation --scope full

bench: deps
	$(PY) -m benchmarks

lint: deps
	$(PY) -m ruff check .

clean:
	rm -rf build out $(STAMP) .pytest_cache
