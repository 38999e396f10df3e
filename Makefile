# msnerf: the stage pipeline synth → prep → train → render → score.
#
#   make                                   embedded scene, method scale_pe, preset cpu
#   make scene=lego method=nerf            real nerf_synthetic data in data/nerf_synthetic/lego
#   make scene=alcove                      the embedded forward-facing scene (LLFF layout, NDC rays)
#   make scene=fern                        a real LLFF capture in data/nerf_llff_data/fern
#   make prep|train|render|score scene=… method=… preset=…   one stage (and what it needs)
#   make compare SEEDS="0 1 2"             every method once per seed; compare.md with spreads
#   make -j2 sweep SCENES=… METHODS=… SEEDS=… preset=…   a whole study, two runs at a time
#   make sweep-slurm …                     the same as Slurm jobs (pipelines/slurm/sweep.sh)
#   make test                              the test suite
#   make tables                            every result table in README.md and docs/, from pipelines/results/
#   make test-slurm                        the Slurm sweep on a local single-node cluster
#   make lpips-weights                     LPIPS weights for score (python3 + torch, torchvision,
#                                          lpips, and the internet once): data/lpips/{alex,vgg}.npz
#   make clean                             remove work/ (outputs); `make distclean` also target/
#
# Each stage's outputs depend on its real inputs (data, configs), so only stages whose
# inputs changed rerun. The binaries are order-only prerequisites: rebuilding the code
# does not retrain; use `make -B` (or delete work/<scene>/<method>) to force a stage.

scene  ?= checkers
method ?= scale_pe
preset ?= cpu
mode   ?= exact
split  ?= test
# A seed other than the preset's (`train --seed`): the run goes to <preset>-seed<seed>.
seed   ?=
# LPIPS backbone for score: alex or vgg. Its weights, data/lpips/<lpips>.npz (make
# lpips-weights), are used when the file exists; otherwise LPIPS is n/a.
lpips  ?= alex
LPIPS_DIR     ?= data/lpips
LPIPS_WEIGHTS ?= $(LPIPS_DIR)/$(lpips).npz
LPIPS_FLAG    := $(if $(wildcard $(LPIPS_WEIGHTS)),--lpips-weights $(LPIPS_WEIGHTS))

CARGO ?= cargo
BIN   := target/release
WORKDIR ?= work
WORK  := $(WORKDIR)/$(scene)
# Runs are kept apart by preset (and by pyramid mode when it is not the default, and by
# seed when one is given).
MODE_SUFFIX := $(if $(filter-out exact,$(mode)),-$(mode))
SEED_SUFFIX  = $(if $(strip $(1)),-seed$(strip $(1)))
PREP  := $(WORK)/prep$(MODE_SUFFIX)
RUN   := $(WORK)/$(method)/$(preset)$(MODE_SUFFIX)$(call SEED_SUFFIX,$(seed))
SEED_FLAG := $(if $(strip $(seed)),--seed $(strip $(seed)))

# Several makes on one scene at once (`make -j`, a sweep, two terminals): the data, prep and
# each run's stages are made under a lock (flock), and a make that waited for it first
# checks whether another one made the target meanwhile ($(1): lock, $(2): target,
# $(3): its prerequisites, $(4): the command). Readers never see a half-written prep.
locked = @mkdir -p $(dir $(1)) && flock $(1) sh -c 'if [ -f $(2) ] && [ -z "$$(find $(3) -newer $(2) 2>/dev/null)" ]; then echo "$(2): made meanwhile by another make"; else echo "$(4)" && $(4); fi'
DATA_LOCK := $(WORK)/.data.lock

SCENE_TOML  := $(firstword $(wildcard pipelines/scenes/$(scene).toml))
METHOD_TOML := $(firstword $(wildcard pipelines/methods/$(method).toml))
PRESET_TOML := $(firstword $(wildcard pipelines/presets/$(preset).toml))
SCENE_KIND  := $(shell sed -n 's/^kind *= *"\([a-z]*\)".*/\1/p' $(SCENE_TOML) 2>/dev/null)

SCENE_FORMAT := $(shell sed -n 's/^format *= *"\([a-z]*\)".*/\1/p' $(SCENE_TOML) 2>/dev/null)

ifeq ($(SCENE_KIND),synthetic)
DATA := $(WORK)/data
else
DATA := $(shell sed -n 's/^data *= *"\([^"]*\)".*/\1/p' $(SCENE_TOML) 2>/dev/null)
endif
# The file whose presence marks a complete dataset: LLFF captures (kind or format "llff")
# hold poses_bounds.npy, Blender datasets transforms_train.json.
ifneq ($(filter llff,$(SCENE_KIND) $(SCENE_FORMAT)),)
DATA_MARK := $(DATA)/poses_bounds.npy
DATA_HELP := Put the LLFF capture '$(scene)' at $(DATA): poses_bounds.npy and images/ (images_4/ ...)
else
DATA_MARK := $(DATA)/transforms_train.json
DATA_HELP := Download nerf_synthetic and put the '$(scene)' scene at $(DATA)
endif

BINS    := $(BIN)/synth $(BIN)/prep $(BIN)/train $(BIN)/render $(BIN)/score $(BIN)/compare $(BIN)/bench $(BIN)/tradeoff
SOURCES := Cargo.toml $(wildcard Cargo.lock src/*.rs src/*/*.rs bin/*.rs pipelines/*/*.toml)

.PHONY: all build synth prep train render score compare bench tradeoff figures lpips-weights test clean distclean check-config
.DELETE_ON_ERROR:

all: score
	@echo
	@cat $(RUN)/scores.md
	@echo
	@echo "outputs: $(RUN)/ (checkpoint.npz, train_log.csv, render/$(split)/, scores.json, scores.md)"

check-config:
	@test -n "$(SCENE_TOML)" || { echo "error: unknown scene '$(scene)': valid scenes are $(notdir $(basename $(wildcard pipelines/scenes/*.toml)))" >&2; exit 2; }
	@test -n "$(METHOD_TOML)" || { echo "error: unknown method '$(method)': valid methods are $(notdir $(basename $(wildcard pipelines/methods/*.toml)))" >&2; exit 2; }
	@test -n "$(PRESET_TOML)" || { echo "error: unknown preset '$(preset)': valid presets are $(notdir $(basename $(wildcard pipelines/presets/*.toml)))" >&2; exit 2; }

build: $(BIN)/.built
$(BIN)/.built: $(SOURCES)
	$(CARGO) build --release
	@touch $@
$(BINS): $(BIN)/.built

# ---- synth (synthetic scenes) or the real dataset. A synthetic scene's data is remade
# when its config changes; real data never depends on the config (a .toml copied or
# edited after the data must not make make look for the data again).
synth: check-config $(DATA_MARK)
ifeq ($(SCENE_KIND),synthetic)
$(DATA_MARK): $(SCENE_TOML) | $(BIN)/.built
	$(call locked,$(DATA_LOCK),$@,$^,$(BIN)/synth --scene $(scene) --out $(DATA))
else
$(DATA_MARK):
	@echo "error: $(DATA_MARK) not found. $(DATA_HELP) (see README.md, 'Real data')." >&2; exit 1
endif

# ---- prep: pyramid and per-ray tables for every split
prep: check-config $(PREP)/$(split)/manifest.json
$(PREP)/test/manifest.json: $(DATA_MARK) $(SCENE_TOML) | $(BIN)/.built
	$(call locked,$(DATA_LOCK),$@,$^,$(BIN)/prep --data $(DATA) --out $(PREP) --scene $(scene) --mode $(mode))
$(PREP)/train/manifest.json $(PREP)/val/manifest.json: $(PREP)/test/manifest.json

# ---- train (resumes an interrupted run; a checkpoint older than its inputs is stale)
train: check-config $(RUN)/train_summary.json
$(RUN)/train_summary.json: $(PREP)/train/manifest.json $(PREP)/val/manifest.json $(METHOD_TOML) $(PRESET_TOML) | $(BIN)/.built
	@mkdir -p $(RUN) && flock $(RUN)/.lock sh -c '\
	  if [ -f $@ ] && [ -z "$$(find $^ -newer $@)" ]; then echo "$@: made meanwhile by another make"; exit 0; fi; \
	  if [ -f $(RUN)/checkpoint.npz ] && [ -n "$$(find $^ -newer $(RUN)/checkpoint.npz)" ]; then \
	    echo "inputs changed since $(RUN)/checkpoint.npz: training from scratch"; rm -f $(RUN)/checkpoint.npz; fi; \
	  echo "$(BIN)/train --prep $(PREP) --out $(RUN) --method $(method) --preset $(preset) $(SEED_FLAG) --resume"; \
	  $(BIN)/train --prep $(PREP) --out $(RUN) --method $(method) --preset $(preset) $(SEED_FLAG) --resume'

# ---- render the chosen split (default: test)
render: check-config $(RUN)/render/$(split)/render_summary.json
$(RUN)/render/$(split)/render_summary.json: $(RUN)/train_summary.json $(PREP)/$(split)/manifest.json | $(BIN)/.built
	$(call locked,$(RUN)/.lock,$@,$^,$(BIN)/render --checkpoint $(RUN)/checkpoint.npz --split $(PREP)/$(split) --out $(RUN)/render/$(split))

# ---- score: PSNR / SSIM / LPIPS per image and scale, the study's table layout (rescored when
# the LPIPS weights file is newer; `make -B score lpips=vgg` to switch backbones)
score: check-config $(RUN)/scores.json
$(RUN)/scores.json: $(RUN)/render/$(split)/render_summary.json $(wildcard $(LPIPS_WEIGHTS)) | $(BIN)/.built
	$(call locked,$(RUN)/.lock,$@,$^,$(BIN)/score --prep $(PREP)/$(split) --render $(RUN)/render/$(split) --out $(RUN) --method $(method) $(LPIPS_FLAG))

# ---- compare: every method on the same prepared data, same budget; SEEDS="0 1 2" trains
# each method once per seed (runs <preset>-seed<k>) and reports mean ± std over seeds.
# A method as <method>@<preset> runs at that preset instead (METHODS="nerf mipnerf
# grid@grid zip@grid": the grid methods beside the MLP methods in one table).
# The runs are make targets, so `make -j2 compare` trains two at once.
METHODS ?= nerf scale_raw scale_pe mipnerf
SEEDS   ?=
comma := ,
empty :=
space := $(empty) $(empty)
# A run as a make target: run/<scene>/<method>/<seed>, seed "-" for the preset's own.
SEED_LIST := $(or $(strip $(SEEDS)),-)
seed_of    = $(filter-out -,$(1))
RUN_NAMES := $(foreach k,$(SEED_LIST),$(preset)$(MODE_SUFFIX)$(call SEED_SUFFIX,$(call seed_of,$(k))))
STAGE_VARS = preset=$(preset) mode=$(mode) split=$(split) lpips=$(lpips) LPIPS_WEIGHTS=$(LPIPS_WEIGHTS) WORKDIR=$(WORKDIR)
COMPARE_RUNS := $(foreach m,$(METHODS),$(foreach k,$(SEED_LIST),run/$(scene)/$(m)/$(k)))
compare: check-config $(COMPARE_RUNS)
	$(BIN)/compare --scene-dir $(WORK) --methods $(subst $(space),$(comma),$(strip $(METHODS))) --split $(split) --run $(subst $(space),$(comma),$(strip $(RUN_NAMES))) --prep $(PREP)
run/%: | $(BIN)/.built
	@set -- $(subst /, ,$*); m=$$2; p=$(preset); case $$m in *@*) p=$${m#*@}; m=$${m%@*};; esac; \
	$(MAKE) --no-print-directory score scene=$$1 method=$$m seed=$$(echo $$3 | sed 's/^-$$//') $(STAGE_VARS) preset=$$p
$(COMPARE_RUNS): run/$(scene)/prep
run/$(scene)/prep: | $(BIN)/.built
	@$(MAKE) --no-print-directory prep scene=$(scene) $(STAGE_VARS)

# ---- sweep: SCENES × METHODS × SEEDS at one preset. Locally every run is a make target
# (`make -j4 sweep`), each scene prepared once before its runs; a run's output goes to
# <run>/sweep.log, a failed run leaves <run>/sweep.failed and the others go on; the sweep
# ends with a list of every run and its state (non-zero exit if any failed) and a
# compare.md per scene whose runs all succeeded. Every run uses the preset's
# [resources] cpus as its thread count, so a sweep is bitwise repeatable anywhere.
# `make sweep-slurm` submits the same runs to Slurm (pipelines/slurm/sweep.sh).
SCENES ?= $(scene)
PRESET_CPUS := $(or $(shell sed -n '/^\[resources\]/,/^\[/s/^cpus *= *\([0-9]*\).*/\1/p' $(PRESET_TOML) 2>/dev/null),1)
SWEEP_RUNS := $(foreach s,$(SCENES),$(foreach m,$(METHODS),$(foreach k,$(SEED_LIST),sweep-run/$(s)/$(m)/$(k))))
.PHONY: sweep sweep-check sweep-runs sweep-slurm test-slurm
sweep-check:
	@for s in $(SCENES); do for m in $(METHODS); do \
	  $(MAKE) --no-print-directory -s check-config scene=$$s method=$$m preset=$(preset) || exit 2; done; done
sweep: sweep-check
	@$(MAKE) --no-print-directory -k sweep-runs; \
	pipelines/slurm/sweep_report.sh --workdir $(WORKDIR) --scenes "$(SCENES)" --methods "$(METHODS)" \
	  --runs "$(RUN_NAMES)" --split $(split) --prep-suffix "$(MODE_SUFFIX)"
sweep-runs: $(SWEEP_RUNS)
sweep-run/%: | $(BIN)/.built
	@set -- $(subst /, ,$*); k=$$(echo $$3 | sed 's/^-$$//'); \
	run=$(WORKDIR)/$$1/$$2/$(preset)$(MODE_SUFFIX)$${k:+-seed$$k}; mkdir -p $$run; rm -f $$run/sweep.failed; \
	if RAYON_NUM_THREADS=$(PRESET_CPUS) $(MAKE) --no-print-directory score scene=$$1 method=$$2 seed=$$k $(STAGE_VARS) > $$run/sweep.log 2>&1; \
	then echo "done   $$run"; else echo "failed: see $$run/sweep.log" > $$run/sweep.failed; echo "FAILED $$run (log: $$run/sweep.log)"; fi
sweep-prep/%: | $(BIN)/.built
	@mkdir -p $(WORKDIR)/$*; if $(MAKE) --no-print-directory prep scene=$* $(STAGE_VARS) > $(WORKDIR)/$*/prep.log 2>&1; \
	then echo "ready  $(WORKDIR)/$*/prep$(MODE_SUFFIX)"; else echo "FAILED prep of $* (log: $(WORKDIR)/$*/prep.log)"; exit 1; fi
define SWEEP_DEP
sweep-run/$(1)/$(2)/$(3): sweep-prep/$(1)
endef
$(foreach s,$(SCENES),$(foreach m,$(METHODS),$(foreach k,$(SEED_LIST),$(eval $(call SWEEP_DEP,$(s),$(m),$(k))))))
sweep-slurm: sweep-check $(BIN)/.built
	pipelines/slurm/sweep.sh --workdir $(WORKDIR) --scenes "$(SCENES)" --methods "$(METHODS)" \
	  --seeds "$(SEED_LIST)" --preset $(preset) --mode $(mode) --split $(split) $(SLURM_FLAGS)

# ---- test-slurm: a single-node Slurm cluster on localhost (Debian's slurm-wlm, munge,
# slurmdbd on MariaDB for sacct), a tiny sweep on it and the same sweep locally; checks
# that every job ran and that both give the same scores bit for bit. Minutes; not in CI.
test-slurm: $(BIN)/.built
	pipelines/slurm/test_slurm.sh

# ---- tradeoff: accuracy vs training time and vs samples per ray, for every method (with
# SEEDS, the mean over seeds and their range as a band)
tradeoff: check-config
	@for k in $(SEED_LIST); do for m in $(METHODS); do p=$(preset); case $$m in *@*) p=$${m#*@}; m=$${m%@*};; esac; \
	  $(MAKE) --no-print-directory train scene=$(scene) method=$$m seed=$$(echo $$k | sed 's/^-$$//') $(STAGE_VARS) preset=$$p || exit 1; done; done
	$(BIN)/tradeoff --scene-dir $(WORK) --run $(subst $(space),$(comma),$(strip $(RUN_NAMES))) --methods $(subst $(space),$(comma),$(strip $(METHODS))) --split $(PREP)/$(split)

# ---- figures: the figures kept in git (pipelines/results/<scene>/): the comparison panels
# of one test image at every scale from `make compare` (of the first seed's run), and the
# trade-off plots from `make tradeoff` where they exist.
FIGURES    := tradeoff_training_d3.png tradeoff_training_mean.png tradeoff_render.png
FIG_DIR    := $(WORK)/tradeoff/$(firstword $(RUN_NAMES))
FIG_IMAGE  ?= r_0
PANEL_DIR  := $(WORK)/compare/$(firstword $(RUN_NAMES))
figures:
	@ls $(PANEL_DIR)/$(FIG_IMAGE)_d*.png >/dev/null 2>&1 || { echo "error: no comparison panels $(PANEL_DIR)/$(FIG_IMAGE)_d*.png: run 'make compare scene=$(scene) preset=$(preset)$(if $(SEEDS), SEEDS=\"$(SEEDS)\")' first" >&2; exit 1; }
	mkdir -p pipelines/results/$(scene)
	for f in $(PANEL_DIR)/$(FIG_IMAGE)_d*.png; do cp $$f pipelines/results/$(scene)/compare_$$(basename $$f); done
	for f in $(FIGURES); do if [ -f $(FIG_DIR)/$$f ]; then cp $(FIG_DIR)/$$f pipelines/results/$(scene)/; fi; done

# ---- bench: training-step and render throughput (reports, asserts nothing)
bench: $(BIN)/.built
	$(BIN)/bench --out work/bench.json

# ---- lpips-weights: the networks of LPIPS (lpips 0.1: AlexNet, VGG-16) for `score`, exported
# from the `lpips` package (pip install torch torchvision lpips; torchvision downloads the
# ImageNet backbones on first use). `score` reads data/lpips/alex.npz by default.
PYTHON    ?= python3
lpips-weights:
	$(PYTHON) pipelines/lpips/lpips_weights.py --net alex --out $(LPIPS_DIR)/alex.npz
	$(PYTHON) pipelines/lpips/lpips_weights.py --net vgg --out $(LPIPS_DIR)/vgg.npz

test:
	$(CARGO) test --release

# ---- tables: every result table of README.md and docs/ from the score files committed under
# pipelines/results/<scene>/<preset>.json (`python3 pipelines/tables.py collect` writes one
# from a study's runs); `make tables-check` fails when a committed table is stale.
.PHONY: tables tables-check
tables:
	$(PYTHON) pipelines/tables.py write
tables-check:
	$(PYTHON) pipelines/tables.py write --check

clean:
	rm -rf work

distclean: clean
	$(CARGO) clean

# ---- zoo: scenes rendered by Mitsuba 3 (not our renderer) into data/zoo/<name>, in the
# nerf_synthetic layout; see pipelines/zoo/README.md. `make zoo` creates the venv
# $(ZOO_VENV) if missing, proves the camera convention (pipelines/zoo/check_conventions.py,
# part 2 runs $(ZOO_PREP) when it exists), then renders every scene not yet complete;
# `make zoo ZOO=zoo_rods,zoo_gloss` renders a subset. Then e.g. `make scene=zoo_rods`.
ZOO        ?=
ZOO_PYTHON ?= python3.11
ZOO_VENV   ?= .venv-zoo
ZOO_PREP   ?= $(BIN)/prep
ZOO_NICE   ?= nice -n 19

.PHONY: zoo zoo-llvm
$(ZOO_VENV)/.installed: pipelines/zoo/requirements.txt
	test -x $(ZOO_VENV)/bin/python || $(ZOO_NICE) $(ZOO_PYTHON) -m venv $(ZOO_VENV)
	$(ZOO_NICE) $(ZOO_VENV)/bin/pip install --quiet -r pipelines/zoo/requirements.txt
	@touch $@

# Mitsuba's vectorised llvm variant needs libLLVM >= 17 (Debian 12 ships 14 and 15, which
# abort on `fminimum`): installed from Debian's packages when none is found, so that the
# zoo is rendered with the variant its spec hash records.
zoo-llvm: $(ZOO_VENV)/.installed
	@$(ZOO_VENV)/bin/python -c 'import sys; sys.path.insert(0, "pipelines/zoo"); import zoo_common as z; sys.exit(z.find_libllvm() is None)' \
	  || { echo "make zoo: no libLLVM >= 17: apt-get install libllvm19"; apt-get update -qq && apt-get install -y -qq libllvm19; }

zoo: $(ZOO_VENV)/.installed zoo-llvm
	@mkdir -p data/zoo
	$(ZOO_NICE) $(ZOO_VENV)/bin/python pipelines/zoo/check_conventions.py --prep $(ZOO_PREP) --report data/zoo/conventions.json
	$(ZOO_NICE) $(ZOO_VENV)/bin/python pipelines/zoo/make_zoo.py $(if $(ZOO),--scenes $(ZOO))
	@$(ZOO_VENV)/bin/python pipelines/zoo/zoo_table.py data/zoo
