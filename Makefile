# nesytamp — the two commands a newcomer needs are `make run` and `make test`.
# Everything the project needs is installed here into .venv (nothing is installed by hand).

PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl
# Ray: no usage stats, no dashboard, nothing leaves loopback.
export RAY_USAGE_STATS_ENABLED := 0

.PHONY: run reproduce compare test lint format bench reliability venv clean chromium shipped-models

# The install: uv (from the registry, into the venv) resolves the same pins as pip in a sixth of
# the time (23 s against 141 s, the same versions). torch 2.13.0 CPU
# is pinned through constraints.txt; its wheel lies on this machine's disk, where pip finds it
# through PIP_FIND_LINKS. uv does not read pip's configuration, so it is given those links, and
# without them (or if uv fails) pip installs as before: a registry torch is a CUDA build.
FIND_LINKS := $(foreach d,$(PIP_FIND_LINKS),--find-links $(d))

$(STAMP): pyproject.toml constraints.txt
	test -d $(VENV) || $(PY) -m venv $(VENV)
	if [ -n "$(FIND_LINKS)" ] && $(BIN)/pip install --quiet uv \
	  && VIRTUAL_ENV=$(abspath $(VENV)) $(BIN)/uv pip install --quiet $(FIND_LINKS) \
	     -c constraints.txt -e '.[dev,viewer]'; then :; else \
	  $(BIN)/pip install --quiet --upgrade pip 2>/dev/null || true; \
	  $(BIN)/pip install --quiet -c constraints.txt -e '.[dev,viewer]'; fi
	$(BIN)/python -c "import torch; assert torch.__version__.endswith('+cpu'), torch.__version__"
	# Rerun's viewer sends usage analytics unless told not to: nothing leaves this machine.
	$(BIN)/rerun analytics disable >/dev/null
	touch $(STAMP)

venv: $(STAMP)

# The main job: the paper's protocol as written (threshold 75, n_th 10, iterations 0-3) on the
# default scenario ("all"), seed 0, in paper mode and in the improved mode side by side on a
# local Ray with two workers; each run's Table IV beside the paper's, then one comparison
# report (runs/experiment/report.html). The pretrained models are the ones shipped in the
# package (`make shipped-models` re-makes them). --max-tasks bounds a run that would not reach
# its last iteration in time (the README's footnote names it).
run: $(STAMP)
	$(BIN)/nesytamp plan
	$(BIN)/nesytamp experiment --ablations paper,improved --workers 2 --max-tasks 500 \
		--out runs/experiment

# The headline table: the evaluation seeds 100-109, paper and improved mode, the paper's
# protocol (threshold 75), updates waited for (bit-reproducible), and the same 400 tasks for
# both modes (the paper's four iterations took 394; the last iteration runs on to the bound). Resumable: a finished run whose
# config and code match is kept, an unfinished one is run again. Writes summary.json, summary.md
# and the report into runs/reproduce, and the headline table into README.md.
reproduce: $(STAMP)
	$(BIN)/nesytamp experiment --ablations paper,improved --seeds 100-109 --workers 2 \
		--threshold 75 --sync-updates --iterations 4 --tasks-last-iteration 400 \
		--max-tasks 400 --out runs/reproduce
	$(BIN)/nesytamp summarize runs/reproduce --headline README.md --command "make reproduce"

# Beyond the paper, measured against it (issue 7): paper vs improved mode, same seed, on the
# default scenario then a return to nominal (forgetting) and with both modalities disturbed;
# 4 runs on a local Ray with 2 workers, one comparison report in runs/compare/report.html.
compare: $(STAMP)
	$(BIN)/nesytamp experiment --scenario all_then_nominal,both_disturbed \
		--ablations paper,improved --workers 2 --out runs/compare

# Re-make the shipped pretrained models (after a change to a model spec, the pretraining data
# or its training; a test fails until then): pretrain from scratch with seed 0 (~5-11 min),
# then copy the models, their report and the run's manifest into the package.
SHIPPED := src/nesytamp/perception/pretrained
shipped-models: $(STAMP)
	rm -rf runs/pretrain-shipped
	$(BIN)/nesytamp pretrain --out runs/pretrain-shipped --seed 0
	rm -rf $(SHIPPED) && mkdir -p $(SHIPPED)
	cp -r runs/pretrain-shipped/models runs/pretrain-shipped/report.json $(SHIPPED)/
	cp runs/pretrain-shipped/data/manifest.json $(SHIPPED)/

# Headless Chromium (Debian's package) checks the HTML report in tests/experiments; installed
# once, only when missing (needs root and the Debian mirrors, as in CI).
CHROMIUM := /usr/bin/chromium
$(CHROMIUM):
	DEBIAN_FRONTEND=noninteractive apt-get update -qq
	DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium

chromium: $(CHROMIUM)

test: $(STAMP) $(CHROMIUM)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	# One worker per core (pytest-xdist); an idle worker steals tests from a busy one, which
	# balances the suite's few long tests (docs/benchmarks.md).
	$(BIN)/pytest -q -n auto --dist worksteal

format: $(STAMP)
	$(BIN)/ruff format src tests benchmarks
	$(BIN)/ruff check --fix src tests benchmarks

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run

# Every reliability family at full size: fuzzing, SIGKILL crash durability, gate, hot-swap,
# simulator faults, force cap, faults through the flow, Ray faults (~15 min on 2 cores) and the
# 2,000-task long run (hours: `python -m tests.reliability --only long-run --long-run-tasks N`
# for a shorter one); prints the table and writes docs/reliability.md (`make test` runs the
# same families on small subsets).
reliability: $(STAMP)
	$(BIN)/python -m tests.reliability

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
