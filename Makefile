# gpsguard — one entry point. `make demo` runs the main job, `make test` the whole suite.
# Everything installs into ./.venv from the project's own files; torch is pinned to the CPU
# build (installed first, so no range can pull a CUDA build).

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= runs

.PHONY: install demo test test-vcan lint evaluate table2 table2-consumer table2-phone defaults bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[train,tools,dev]'
	touch $(STAMP)

# The main job: the daemon in-process on a virtual CAN bus and a pty GPS, replaying the
# built-in drive with the four attacks scripted in (10x real time, about a minute).
demo: install
	$(BIN)/gpsguard demo --out $(OUT)/demo --json-out $(OUT)/demo/summary.json

test: install lint
	$(BIN)/python -m pytest -q --durations=15

# The real-SocketCAN bench alone: vcan0 directly, or a VM where the kernel has no CAN.
test-vcan: install
	scripts/vcan-bench

lint: install
	$(BIN)/ruff check daemon tools tests
	$(BIN)/mypy daemon tools tests

# The evaluation on the bundled model and calibration with a small default set:
# two 10-minute hdd-like drives (seeds 0-1), every attack, 2 repeats.
evaluate: install
	$(BIN)/gpsguard synth --out $(OUT)/evaluate/sessions --sessions 2 --minutes 10 --seed 0 --quiet
	$(BIN)/gpsguard evaluate $(OUT)/evaluate/sessions --repeats 2 --report-dir $(OUT)/evaluate/report

# The paper's protocol: 5 hdd-like sessions of 20 minutes (seeds 0-4), 5 repeats.
table2: install
	$(BIN)/gpsguard synth --out $(OUT)/table2/sessions --sessions 5 --minutes 20 --seed 0 --quiet
	$(BIN)/gpsguard evaluate $(OUT)/table2/sessions --repeats 5 --seed 0 --report-dir $(OUT)/table2/report

# Consumer sessions: evaluate picks the bundled model-consumer.npz and calibration-consumer.json.
table2-consumer: install
	$(BIN)/gpsguard synth --out $(OUT)/table2-consumer/sessions --sessions 5 --minutes 20 --seed 0 \
		--profile consumer --quiet
	$(BIN)/gpsguard evaluate $(OUT)/table2-consumer/sessions --repeats 5 --seed 0 \
		--report-dir $(OUT)/table2-consumer/report

# Phone sessions (1 Hz, the receiver's own filter, a MEMS gyro): the bundled phone files.
table2-phone: install
	$(BIN)/gpsguard synth --out $(OUT)/table2-phone/sessions --sessions 5 --minutes 20 --seed 0 \
		--profile phone --quiet
	$(BIN)/gpsguard evaluate $(OUT)/table2-phone/sessions --repeats 5 --seed 0 \
		--report-dir $(OUT)/table2-phone/report

# The performance figures of docs/benchmarks.md, measured in one run (about 21 minutes;
# BENCH_ARGS=--quick for a quick look, BENCH_ARGS="--only core,latency" for some parts).
bench: install
	mkdir -p $(OUT)/bench
	$(BIN)/gpsguard bench --json-out $(OUT)/bench/bench.json --details-out $(OUT)/bench/details.json \
		$(BENCH_ARGS)

# Regenerate the bundled model and calibrations (seeds in tools/gpsguard_tools/commands/defaults.py).
defaults: install
	$(BIN)/gpsguard defaults

clean:
	rm -rf $(OUT)
