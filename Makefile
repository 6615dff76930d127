# Two commands on a fresh machine: `make demo` (set-up + a real run) and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
RUNS    ?= runs
export NUMBA_CACHE_DIR ?= $(CURDIR)/.numba_cache
# pytest-xdist workers of `make test`: much of the suite waits on servers, browsers and subprocesses
TEST_WORKERS ?= 2

.PHONY: install demo test bench dashboard clean

install: $(STAMP)

# Reinstall only when the project's dependency list changes. An editable install leaves the project's
# modules uncompiled: where PYTHONDONTWRITEBYTECODE is set (CI, some containers) every `tirl` command
# would compile them again (0.1-0.2 s of CPU per command, measured), so they are compiled once here.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -e '.[test,ray]'
	$(BIN)/python -m compileall -q tirl tirl_core tirl_logging tirl_report dashboard
	touch $(STAMP)

demo: install
	$(BIN)/tirl run --preset exp3 --sparsity 0.6 --seed 0 --out $(RUNS)
	@echo
	@echo "Look at it:  make dashboard                     (Streamlit on http://127.0.0.1:8501: trust maps, curves, replay)"
	@echo "             $(BIN)/tirl runs --out $(RUNS)      (list the store; tirl open <run_id> opens the Rerun viewer)"

# lint-imports first: the rooms' import contracts (pyproject.toml) fail the suite before any test runs;
# the 20 slowest tests close every run's output, so what a change costs the suite is seen where it lands
test: install
	$(BIN)/lint-imports --no-cache
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --durations=20

bench: install
	$(BIN)/python bench/bench.py

dashboard: install
	$(BIN)/streamlit run dashboard/app.py --server.address 127.0.0.1 --server.port 8501 --server.headless true -- --runs $(RUNS)

clean:
	rm -rf $(VENV) .numba_cache .pytest_cache
