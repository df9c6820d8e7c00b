PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
VIDEOS ?=
OUT    ?= dataset
RECIPE ?= stages/wsvd.toml
WORKERS ?=

.PHONY: install test test-fast lint dataset bench bench-scale schema docs figure accuracy clean

# Asked for by name, before what pyproject.toml asks (pip resolves what the command line names
# first): torch's CPU build, which `torch==2.13.0` lets pip swap for PyPI's CUDA build and its
# 2.5 GB of nvidia wheels (it did, backtracking); and s3fs with boto3 in the range its
# aiobotocore takes, which moto's boto3 otherwise meets only after pip has walked back through
# every aiobotocore and s3fs (about 290 downloads and 65 CPU s of resolving; 130 and 17 s so).
# torch's wheel is local here (/opt/wheels); elsewhere set
# PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu, or PINS= for pip's own choice.
PINS ?= torch==2.13.0+cpu 's3fs[boto3]'

$(BIN)/wsvdcurate: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[train,test,ray]' $(PINS)
	touch $@

install: $(BIN)/wsvdcurate

# The tests on every core (pytest-xdist); test-fast leaves out the `slow` ones (docs/testing.md).
TEST_WORKERS ?= auto
PYTEST = $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder

test: install
	$(PYTEST)

test-fast: install
	$(PYTEST) -m "not slow"

lint: install
	$(BIN)/ruff check wsvdcurate tests benchmarks

schema: install
	$(BIN)/wsvdcurate schema manifests/schema/manifest.schema.json

# Without VIDEOS=, run on the embedded sample (made from scikit-image's Middlebury pair).
dataset: install
ifeq ($(strip $(VIDEOS)),)
	$(BIN)/wsvdcurate sample sample/wsvd_sample_sbs.mp4
	$(BIN)/wsvdcurate run sample --out $(OUT) --recipe $(RECIPE) $(if $(WORKERS),--workers $(WORKERS))
else
	$(BIN)/wsvdcurate run $(VIDEOS) --out $(OUT) --recipe $(RECIPE) $(if $(WORKERS),--workers $(WORKERS))
endif
	@echo "results: $(OUT)/manifests (one JSON per video), $(OUT)/frames (EXR + images)"
	$(BIN)/wsvdcurate inspect $(OUT)

# Speed and memory (benchmarks/, read in docs/performance.md); what it prints also goes to
# docs/bench-figures.md. BENCH_ARGS=--quick: shorter clips; --only SECTION: one section. The
# scale section is bench-scale's (its own file). BASE=COMMIT: this tree against COMMIT's, as
# ratios (printed only; docs/performance.md).
BASE ?=
bench: install
ifeq ($(strip $(BASE)),)
	$(BIN)/python -m benchmarks --figures docs/bench-figures.md --skip scale $(BENCH_ARGS)
else
	$(BIN)/python -m benchmarks --base $(BASE) --skip scale $(BENCH_ARGS)
endif

# The scale section alone (OUTs of 10,000 and 100,000 videos; about 2 GB under bench-out/),
# into docs/scale-figures.md.
bench-scale: install
	$(BIN)/python -m benchmarks --only scale --figures docs/scale-figures.md

# docs/recipe-settings.md: every recipe setting and backend option, from the code.
docs: install
	$(BIN)/python -m wsvdcurate.reference docs/recipe-settings.md

# The README's pictures: the embedded sample run and reviewed, its first accepted shot drawn as
# the review page draws it (left view, disparity with its scale, valid mask); and its report's
# figure of the disparity-range check (distribution, threshold, curve).
FIGURE_DIR = build/figure
figure: install
	rm -rf $(FIGURE_DIR)
	$(BIN)/wsvdcurate sample $(FIGURE_DIR)/videos/wsvd_sample_sbs.mp4
	$(BIN)/wsvdcurate run $(FIGURE_DIR)/videos --out $(FIGURE_DIR)/dataset --log-level warning
	$(BIN)/wsvdcurate review $(FIGURE_DIR)/dataset
	$(BIN)/python -m wsvdcurate.review.figure $(FIGURE_DIR)/dataset docs/figures/sample-shot.png
	$(BIN)/wsvdcurate report $(FIGURE_DIR)/dataset
	cp $(FIGURE_DIR)/dataset/report/check-disparity_range.png docs/figures/report-disparity-range.png

# docs/accuracy-figures.md: disparity against ground truth (needs the real test data,
# WSVD_TEST_DATA; docs/testing.md).
accuracy: install
	$(BIN)/python tests/accuracy_figures.py docs/accuracy-figures.md

clean:
	rm -rf $(VENV) sample dataset bench-out build
