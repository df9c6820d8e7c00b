PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
VIDEOS ?=
OUT    ?= dataset
RECIPE ?= stages/wsvd.toml
WORKERS ?=

.PHONY: install test lint dataset bench schema clean

$(BIN)/wsvdcurate: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[train,test,ray]'
	touch $@

install: $(BIN)/wsvdcurate

test: install
	$(BIN)/python -m pytest

lint: install
	$(BIN)/ruff check wsvdcurate tests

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

bench: install
	$(BIN)/python -m wsvdcurate.bench

clean:
	rm -rf $(VENV) sample dataset bench-out
