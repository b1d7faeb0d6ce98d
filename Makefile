# cdmtool — the two quick-start commands are `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    := out
# a failing command inside a pipeline (`cdmtool … | tee …`) fails the recipe
SHELL  := /bin/bash
.SHELLFLAGS := -o pipefail -ec

.PHONY: demo test chromium bench bench-io completions examples clean

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# Reinstall only when the project's metadata changes (the install is editable).
$(VENV)/.installed: pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet -e '.[test]'
	touch $@ $(VENV)/.installed

# numba compiles the arm model's kernels for the dynamics (~6 s), the closed loop's (the
# controller, unwrapping, the plant's readings, the compiled chunk of ticks: ~9 s) and the
# stream's (the compiled receive, the socketcand parser, the limit checks) and the planner's
# batch pass (cdmtool/planning/kernels.py) into the
# __pycache__ folders beside them, keyed on each file's time and size: compile them once here,
# after installing, not in the first test or simulation of a fresh clone.
KERNEL_SOURCES := cdmtool/model/kernels.py cdmtool/model/engine.py cdmtool/jit.py cdmtool/control/kernels.py \
	cdmtool/drives/unwrap.py cdmtool/runtime/plant.py cdmtool/runtime/loop.py \
	cdmtool/drives/link.py cdmtool/drives/socketcand_client.py cdmtool/drives/c610.py \
	cdmtool/drives/tension.py cdmtool/runtime/stream.py cdmtool/planning/kernels.py \
	cdmtool/runtime/faults.py
$(VENV)/.kernels: $(KERNEL_SOURCES) | $(VENV)/.installed
	$(PY) -m cdmtool.model.engine
	$(PY) -m cdmtool.runtime.simulate
	$(PY) -m cdmtool.runtime.stream
	$(PY) -m cdmtool.planning.continuous
	touch $@

CDM    := $(VENV)/bin/cdmtool
JOBS   := cases asymmetric twelve_cables poses

# Plans every example job of profiles/ on the built-in defaults: profiles, figures and a
# summary under out/ (out/summary.txt is what the commands printed).
demo: $(VENV)/.installed $(VENV)/.kernels
	rm -rf $(OUT) && mkdir -p $(OUT)/fig5
	$(CDM) config show > $(OUT)/config.toml
	for job in $(JOBS); do \
		$(CDM) plan batch profiles/$$job.toml -o $(OUT)/$$job --plot | tee -a $(OUT)/summary.txt || exit 1; \
	done
	$(CDM) plan move -d 2.618,-1.309,-1.309,4.534,-4.534,0,3.927,-7.854,3.927,0,-9.069,9.069 \
		--compare ruckig,jacobian -o $(OUT)/fig5/profile.csv --plot $(OUT)/fig5/fig5.png \
		--json > $(OUT)/fig5/summary.json
	mkdir -p $(OUT)/sim
	$(CDM) sim statics --load-g 100 --gravity 10 --sliders 0 0 0 0 0 0 0 0 0 0 0 0 \
		| tee -a $(OUT)/summary.txt
	$(CDM) sim statics --load-g 100 --gravity 10 --sliders 0 0 0 0 0 0 0 0 0 0 0 0 --json \
		> $(OUT)/sim/statics_100g.json
	$(CDM) plan move --to-joints 0 12 0 0 0 10 8 0 -o $(OUT)/sim/bend.csv \
		--plot $(OUT)/sim/bend.png | tee -a $(OUT)/summary.txt
	$(CDM) sim load | tee -a $(OUT)/summary.txt
	$(CDM) sim stiffness -o $(OUT)/stiffness | tee -a $(OUT)/summary.txt
	$(CDM) sim stiffness-map -o $(OUT)/stiffness-map | tee -a $(OUT)/summary.txt
	mkdir -p $(OUT)/calibration
	$(CDM) analyze calibrate $(OUT)/stiffness/*.mcap -o $(OUT)/calibration/calibrated.toml \
		--plot $(OUT)/calibration/calibration.png | tee -a $(OUT)/summary.txt
	mkdir -p $(OUT)/stream
	$(CDM) --config configs/emulated-arm.toml stream $(OUT)/sim/bend.csv --sim --load-g 100 \
		-o $(OUT)/stream/bend-100g.mcap | tee -a $(OUT)/summary.txt
	$(CDM) log export $(OUT)/stream/bend-100g.mcap --candump $(OUT)/stream/bend-100g.log
	$(CDM) analyze report $(OUT)/stiffness/*.mcap $(OUT)/stream/bend-100g.mcap \
		-o $(OUT)/report | tee -a $(OUT)/summary.txt
	@echo "demo: results and figures in $(OUT)/ (summary: $(OUT)/summary.txt, Fig. 5: $(OUT)/fig5/fig5.png, Fig. 11: $(OUT)/stiffness/fig11.png, calibration: $(OUT)/calibration/calibrated.toml, report: $(OUT)/report/report.html)"

# The report's browser test (tests/test_report_browser.py) opens its page in Debian's chromium,
# installed here with apt-get when it is missing; never a downloaded browser. If it cannot be
# installed (no root, no sudo, no network) the test is skipped, and make test goes on.
SUDO   := $(shell [ "$$(id -u)" -eq 0 ] || echo sudo)
chromium:
	@test -x /usr/bin/chromium || { echo "installing Debian's chromium (apt-get) for the report's browser test"; \
		$(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq chromium \
		|| echo "could not install chromium: the browser test will be skipped"; }

# The layering contracts of pyproject.toml ([tool.importlinter]) first, then the suite.
test: $(VENV)/.installed-test $(VENV)/.kernels chromium
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q

bench: $(VENV)/.installed $(VENV)/.kernels
	$(PY) bench/bench_planner.py
	$(PY) bench/bench_long_boxes.py
	$(PY) bench/bench_model.py
	$(PY) bench/bench_control.py
	$(PY) bench/bench_sim.py
	$(PY) bench/bench_loop_figure.py
	$(PY) bench/bench_startup.py
	$(PY) bench/bench_stream.py
	$(PY) bench/bench_canlog.py

# profile writing beside pandas, and a 10,000-move batch (~4 min, 5 GB in a temporary folder)
bench-io: $(VENV)/.installed
	$(PY) bench/bench_io.py

# The example logs shipped in logs/ (a run log and the candump log of the same run, and its
# profile), remade: a short pose move streamed to the emulated arm with 100 g.
EXAMPLE := logs/example
examples: $(VENV)/.installed $(VENV)/.kernels
	rm -f $(EXAMPLE)-stream.mcap $(EXAMPLE)-stream.log $(EXAMPLE)-profile.csv $(EXAMPLE)-profile.json
	$(CDM) plan move --to-joints 0 4 0 0 0 3 0 0 -o $(EXAMPLE)-profile.csv
	$(CDM) --config configs/emulated-arm.toml stream $(EXAMPLE)-profile.csv --sim --load-g 100 \
		-o $(EXAMPLE)-stream.mcap
	$(CDM) log export $(EXAMPLE)-stream.mcap --candump $(EXAMPLE)-stream.log

completions: $(VENV)/.installed
	$(PY) -m cdmtool.cli.completions completions

clean:
	rm -rf $(OUT) .pytest_cache .hypothesis
