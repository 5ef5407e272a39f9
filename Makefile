# Everything bootstraps a local venv from pyproject.toml; nothing else is needed but python3 and make.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-test
RUN_STAMP := $(VENV)/.installed-run
PIP    := $(PY) -m pip install --quiet --disable-pip-version-check
# pytest-xdist: the suite on every core (2 here); `make test JOBS=1` runs it in one process
JOBS   ?= auto

.PHONY: run test test-fast bench eval diagram docs-figures clean mutate

$(PY):
	$(PYTHON) -m venv $(VENV)

# A match needs the package alone (no test or cluster extras).
$(RUN_STAMP): pyproject.toml | $(PY)
	$(PIP) -e .
	@touch $@

# The tests also run the Ray engine and Optuna studies (the cluster extra), the reference
# AprilTag 3 detector (the apriltag extra) and the MuJoCo arena (the mujoco extra).
$(STAMP): pyproject.toml | $(PY)
	$(PIP) -e '.[test,cluster,apriltag,mujoco]'
	@touch $@ $(RUN_STAMP)

run: $(RUN_STAMP)
	$(PY) -m app --team blue

test: $(STAMP)
	$(PY) -m pytest -q -n $(JOBS)

test-fast: $(STAMP)
	$(PY) -m pytest -q -n $(JOBS) -m "not slow"

bench: $(STAMP)
	$(PY) benchmarks/ik.py
	$(PY) benchmarks/trajectory.py

# Mutation testing (not part of `make test`): one file at a time, niced, each mutant checked by
# the fast tests that reach it. `make mutate MUTATE=states/machine.py` runs one file;
# FILE:NAME,NAME runs only the functions whose mutmut names start so (x_f: a function f,
# xǁCǁ: the methods of class C).
MUTATE ?= app/match/safety.py app/backends/sim/referee.py states/actions/context.py \
          states/actions/scan.py states/actions/grasp.py states/actions/place.py \
          states/actions/dynamic.py states/actions/recover.py states/controller.py states/machine.py states/skills.py motion/grasp.py \
          app/backends/sim/monitor.py app/backends/sim/robot.py:x_fingers_done \
          app/perception/turntable.py app/perception/handeye.py \
          app/commands/eval.py:x_summarize,x__diagnosis,x__state_at,x_aggregate,x__spread,x__timing_and_calibration,x__head_to_head \
          app/commands/tournament.py:x__side,x__views,x_pairs,x_table \
          app/backends/course/emulation.py \
          app/backends/course/adapter.py:x_stream_refusal,xǁStreamTolerancesǁ,xǁStreamWatchǁ \
          app/backends/course/bridge.py app/backends/course/client.py
MUTATE_JOBS ?= 1

$(VENV)/.mutate: $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test,mutate]'
	@touch $@

mutate: $(VENV)/.mutate
	@mkdir -p mutants
	@set -f; for f in $(MUTATE); do p=$${f%%:*}; m=$$(echo $${p%.py} | tr / .); names=x; \
	  case $$f in *:*) names=$$(echo $${f#*:} | tr , ' ');; esac; \
	  globs=; for n in $$names; do globs="$$globs $$m.$$n*"; done; echo "mutmut: $$f"; \
	  nice -n 10 $(VENV)/bin/mutmut run --max-children $(MUTATE_JOBS) $$globs \
	    > mutants/run.log 2>&1 || { tail -20 mutants/run.log; exit 1; }; done
	$(PY) tools/mutation_score.py

# The README's example figure and video still (one recorded match: several minutes).
docs-figures: $(STAMP)
	$(PY) docs/make_figures.py

clean:
	rm -rf $(VENV) build *.egg-info mutants
