# Radiosity Baker: set-up, sample bake, tests, benchmark.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup bake preview test test-fast lint accuracy bench samples extension clean real-scenes bench-real viewer

setup: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip==24.3.1
	$(PY) -m pip install --quiet -r requirements.lock
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

# the glTF viewer's JavaScript (three.js, playwright-core, the Khronos glTF validator; pinned
# in viewer/package-lock.json) into viewer/node_modules; without npm the viewer tests skip
VIEWER_STAMP := viewer/node_modules/.installed
viewer:
	@if command -v npm >/dev/null 2>&1; then $(MAKE) --no-print-directory $(VIEWER_STAMP); \
	else echo "npm not found: the glTF validator and viewer tests will skip"; fi

$(VIEWER_STAMP): viewer/package.json viewer/package-lock.json
	cd viewer && npm ci --no-audit --no-fund --loglevel=error
	@touch $@

samples: setup
	$(PY) sample_blends/make_samples.py

bake: setup
	$(PY) -m radiosity_baker bake sample_blends/cornell_box.blend --out out --resolution 64
	@echo "Baked: see out/cornell_box/ (EXR per object, cornell_box.blend, report.json)"

preview: bake
	$(PY) scripts/render_preview.py out/cornell_box/cornell_box.blend docs/cornell_box.png

lint: setup
	$(PY) -m ruff check .

test: setup lint viewer
	$(PY) -m pytest -q tests

# the inner loop: every test but the slow files (Cycles bakes, the extension, the benchmarks'
# harness; tests/conftest.py)
test-fast: setup lint viewer
	$(PY) -m pytest -q -m "not slow" tests

# accuracy against Cycles for every sample scene (about 10 minutes on 2 cores, Cycles cached
# in bench/out/cycles_cache afterwards); writes bench/out/accuracy.md and accuracy.json
accuracy: setup
	$(PY) bench/accuracy.py --resolution 64 --samples 1024 --preset default

# time versus error against Cycles (issue 4): about 45 minutes on 2 cores with a cold Cycles
# cache (bench/out/cycles_cache; re-runs about 7 minutes); writes bench/out/speed.md/.json/.png
bench: setup
	$(PY) bench/speed.py --resolution 64 --presets draft default high \
		--samples 16 64 256 1024 --ref-samples 2048

# real-scene corpus (README "Real scenes"): builds bench/real_scenes/*.blend from fetched
# snapshots of the source repositories (SNAPSHOTS = folder of <owner>+<name>/repo git dirs);
# then the real-scene benchmark: writes bench/out/real/real.md/.json/.png
SNAPSHOTS ?= /work/.mirror
real-scenes: setup
	$(PY) bench/real_scenes.py --snapshots $(SNAPSHOTS)

bench-real: setup
	$(PY) bench/real.py

# Blender extension zips, one per platform, with the scipy / embreex / xatlas wheels for
# Python 3.11 and 3.13 (wheels cached in build/wheels): dist/radiosity_baker-<version>-<platform>.zip
extension: setup
	$(PY) scripts/build_extension.py

clean:
	rm -rf out .pytest_cache build dist
