# Two commands: `make demo` and `make test`. Each builds .venv on a fresh machine first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
DEMO := demo_out
# runs a demo stage and logs its command line for demo_out/REPORT.md
LOG := sh scripts/logged.sh $(DEMO)/COMMANDS.txt

.PHONY: demo test bench reproduce clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# torch first and pinned: an unpinned resolve would download a multi-GB CUDA build
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[data,model,plots,test]'
	touch $(STAMP)

demo: $(STAMP)
	rm -rf $(DEMO)
	mkdir -p $(DEMO)
	$(LOG) $(VENV)/bin/tofg-data synth $(DEMO)/nuplan --logs 10 --duration-s 60 --seed 0 --workers 2 \
		--location us-nv-las-vegas-strip --location sg-one-north --report --plot
	$(LOG) $(VENV)/bin/tofg-data ingest $(DEMO)/nuplan/nuplan-v1.1/splits/mini --maps $(DEMO)/nuplan/maps \
		--out $(DEMO)/scenes --workers 2
	$(LOG) $(VENV)/bin/tofg-data mine $(DEMO)/scenes --kind lane-change --out $(DEMO)/lane_changes.parquet
	$(LOG) $(VENV)/bin/tofg-data mine $(DEMO)/scenes --kind random --out $(DEMO)/random.parquet
	$(LOG) $(VENV)/bin/tofg-data split $(DEMO)/lane_changes.parquet --ratios 0.7,0.15,0.15 --seed 0
	$(LOG) $(VENV)/bin/tofg-data split $(DEMO)/random.parquet --ratios 0.7,0.15,0.15 --seed 0
	$(LOG) $(VENV)/bin/tofg-data build $(DEMO)/scenes $(DEMO)/lane_changes.parquet --out $(DEMO)/shards \
		--preset fast --workers 2
	$(LOG) $(VENV)/bin/tofg-data verify $(DEMO)/shards
	$(LOG) $(VENV)/bin/tofg-data inspect $(DEMO)/shards
	$(LOG) $(VENV)/bin/tofg-data render --scenes $(DEMO)/scenes --scenarios $(DEMO)/lane_changes.parquet \
		--scenario 0 --preset fast --out $(DEMO)/sample.png
	# a brief TOFG-GAT run (the smoke budget, 2 epochs of batch 8; the paper protocol is the default) on shards of the
	# random anchors, which fill all three splits (the few lane changes of ten minutes of driving do not), and the
	# constant-velocity floor beside it; then every model for one epoch, side by side
	$(LOG) $(VENV)/bin/tofg-data build $(DEMO)/scenes $(DEMO)/random.parquet --out $(DEMO)/shards_random \
		--preset fast --workers 2
	$(LOG) $(VENV)/bin/tofg-data card $(DEMO)/shards_random --scenes $(DEMO)/scenes --name "TOFG demo shards"
	$(LOG) $(VENV)/bin/tofg-model train --shards $(DEMO)/shards_random --model tofg-gat --out $(DEMO)/runs/fast \
		--budget smoke --epochs 2 --batch-size 8
	$(LOG) $(VENV)/bin/tofg-model evaluate --shards $(DEMO)/shards_random --checkpoint $(DEMO)/runs/fast/best.pt \
		--split test
	$(LOG) $(VENV)/bin/tofg-model evaluate --shards $(DEMO)/shards_random --model constant-velocity --split test
	$(LOG) $(VENV)/bin/tofg-model compare --shards $(DEMO)/shards_random --models paper --budget smoke \
		--out $(DEMO)/compare
	# closed loop (Table IV): the demo checkpoint against the expert and constant velocity on a few test drives, and its
	# attention on a test sample (Fig. 5)
	$(LOG) $(VENV)/bin/tofg-model simulate --scenes $(DEMO)/scenes --scenarios $(DEMO)/random.parquet --split test \
		--checkpoint $(DEMO)/runs/fast/best.pt --planners expert,constant-velocity --num 3 --duration-s 10 --workers 2 \
		--out $(DEMO)/simulate
	$(LOG) $(VENV)/bin/tofg-model attention --checkpoint $(DEMO)/runs/fast/best.pt --shards $(DEMO)/shards_random \
		--sample 0 --top 5 --out $(DEMO)/attention.png
	$(VENV)/bin/tofg-model report $(DEMO)

# the paper's Tables I, III and IV end to end on a synthetic world (tofg_model/experiments/reproduce.py); BUDGET=cpu|paper|smoke.
# Resumes when run again; RESULTS.md and its pictures land in results/<budget>/
BUDGET ?= cpu
reproduce: $(STAMP)
	$(VENV)/bin/tofg-model reproduce --budget $(BUDGET) --out reproduce_out/$(BUDGET) --results results/$(BUDGET)

test: $(STAMP)
	$(PY) -m pytest -q -n 2

bench: $(STAMP)
	$(PY) benchmarks/bench_synth.py
	$(PY) benchmarks/bench_log_db.py
	$(PY) benchmarks/bench_maps.py
	$(PY) benchmarks/bench_ingest.py
	$(PY) benchmarks/bench_mining.py
	$(PY) benchmarks/bench_tofg.py
	$(PY) benchmarks/bench_shards.py
	$(PY) benchmarks/bench_model.py
	$(PY) benchmarks/bench_simulate.py

clean:
	rm -rf $(VENV) $(DEMO) reproduce_out .pytest_cache
