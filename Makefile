# ltrace: the README's commands. Every target sets up the environment first when needed.
PY      := .venv/bin/python
LTRACE  := .venv/bin/ltrace
STAMP   := .venv/.installed
export LTRACE_DATA ?= $(abspath ../shared/data)

.PHONY: setup test demo bench eval clean llvm

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip >/dev/null 2>&1 || true
	$(PY) -m pip install -q -e '.[dev]' 2>&1 | grep -v "is ignored" || true
	$(PY) -c "import ltcli, torch, mitsuba, OpenEXR, OpenImageIO, trimesh, embreex, numba" 
	@$(MAKE) --no-print-directory llvm
	@touch $(STAMP)

# Mitsuba's llvm_ad_rgb variant needs libLLVM >= 17; install Debian's libllvm19 when we can
# (root + apt). Without it ltrace falls back to scalar_rgb.
llvm:
	@if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1 && ! ls /usr/lib/x86_64-linux-gnu/libLLVM.so.19* >/dev/null 2>&1; then \
	  (apt-get install -y -qq libllvm19 >/dev/null 2>&1 || (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq libllvm19 >/dev/null 2>&1)) \
	    && echo "installed libllvm19 for Mitsuba's llvm variant" || echo "libllvm19 not installed: Mitsuba uses scalar_rgb"; \
	fi

test: setup
	$(PY) tests/run_pytest.py

demo: setup
	$(LTRACE) demo

bench: setup
	$(LTRACE) bench all

eval: setup
	$(LTRACE) eval-report

clean:
	rm -rf runs reports/cache .pytest_cache

# README "Built-in scenes" contact sheets (docs/scenes/<scene>.png, each < 150 KB).
.PHONY: scenes-readme
scenes-readme: setup
	$(PY) -m ltcli.synth.sheet docs/scenes $(LTRACE_DATA)/probes/blender_studiolights
