# meshfusion set-up and checks. On a fresh Debian 12 machine with Python 3.11:
#   make demo    set everything up, run "a red cube" with the fast preset, print where the mesh is
#   make test    set everything up, run the test suite
# GPU users: install your CUDA build of torch into .venv first (it is kept), or pick the torch
# to install with TORCH_SPEC, e.g.  make TORCH_SPEC=torch test   (any torch already installed).

PYTHON     ?= python3.11
VENV       ?= .venv
TORCH_SPEC ?= torch==2.13.0
BIN        := $(VENV)/bin
STAMP      := $(VENV)/.meshfusion-installed
DEMO_DIR   ?= runs/demo

.PHONY: setup syslibs testlibs test demo bench stability

setup: syslibs $(STAMP)

# moderngl renders headless through EGL: Debian's libegl1 and libgl1 (measured on Debian 12).
syslibs:
	@if $(PYTHON) -c "import ctypes.util, glob, sys; \
	found = lambda n, f: ctypes.util.find_library(n) or glob.glob('/usr/lib*/**/' + f, recursive=True) or glob.glob('/lib*/**/' + f, recursive=True); \
	sys.exit(0 if found('EGL', 'libEGL.so.1') and found('GL', 'libGL.so.1') else 1)" 2>/dev/null; then \
	  :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing the system libraries moderngl needs headless: libegl1 libgl1"; \
	  apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends libegl1 libgl1; \
	else \
	  echo "meshfusion needs the system libraries libEGL and libGL (headless rendering with moderngl)."; \
	  echo "Install them, then rerun make:  sudo apt-get install libegl1 libgl1   (Debian/Ubuntu)"; \
	  exit 1; \
	fi

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "$(PYTHON) not found: install Python 3.11 (Debian 12: apt-get install python3 python3-venv), or pass PYTHON=/path/to/python3.11"; exit 1; }
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    rm -rf $(VENV); apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q python3-venv && $(PYTHON) -m venv $(VENV); \
	  else echo "could not create $(VENV): install the venv module (Debian: sudo apt-get install python3-venv)"; exit 1; fi; }
	# torch first, from TORCH_SPEC (the pinned CPU build by default; an installed torch that satisfies it is kept).
	$(BIN)/python -m pip install "$(TORCH_SPEC)"
	# The other dependencies from pyproject.toml, without touching torch, then meshfusion itself (editable).
	$(BIN)/python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
	deps = p['dependencies'] + p.get('optional-dependencies', {}).get('test', []); \
	print('\n'.join(d for d in deps if not d.replace(' ', '').lower().startswith(('torch=', 'torch>', 'torch<', 'torch~', 'torch!')) and d.strip().lower() != 'torch'))" > $(VENV)/requirements-no-torch.txt
	$(BIN)/python -m pip install -r $(VENV)/requirements-no-torch.txt
	$(BIN)/python -m pip install --no-deps -e .
	@touch $(STAMP)

# The report test opens DIR/report.html in headless Chromium (Debian's chromium package).
testlibs:
	@if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then \
	  :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing headless Chromium for the report test: chromium"; \
	  apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends chromium; \
	else \
	  echo "the tests need Chromium (the report test renders report.html headless)."; \
	  echo "Install it, then rerun make:  sudo apt-get install chromium   (Debian/Ubuntu)"; \
	  exit 1; \
	fi

test: setup testlibs
	$(BIN)/python -m pytest -q

demo: setup
	$(BIN)/meshfusion run "a red cube" --preset fast --out $(DEMO_DIR)
	@echo
	@echo "mesh:    $(DEMO_DIR)/mesh.glb  (also mesh.obj, mesh.ply)"
	@if [ -f $(DEMO_DIR)/preview.png ]; then echo "preview: $(DEMO_DIR)/preview.png"; else echo "preview: (none written by the stages yet)"; fi
	@if [ -f $(DEMO_DIR)/report.html ]; then echo "report:  $(DEMO_DIR)/report.html  (previews, loss curves, timings, scores; opens offline)"; fi
	@echo "details: $(BIN)/meshfusion info $(DEMO_DIR)"

bench: setup
	$(BIN)/python -m pip install -q "pymeshlab>=2023.12"
	@set -e; for f in bench/bench_*.py; do echo "== $$f"; $(BIN)/python $$f; done

# The failure-mode suite: measured rates, compared with the recorded ones (exit 1 if any got worse).
stability: setup
	$(BIN)/python -m meshfusion.eval.stability --out bench_out/stability
