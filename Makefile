# Thin wrapper over the real commands (see README.md).
PYTHON ?= python3
OUT ?= study-out

.PHONY: setup setup-dev generate build test study bench latex check-generated clean wheel

# setup: the build requirements (pyproject.toml's [build-system]) go into the environment itself, once, instead of
# into an isolated copy the installer makes and throws away (11 s here); scripts/pip-install.sh installs through uv
# when it can be had (the dependencies: ~31 s with pip -> ~3 s), else through pip --no-compile
BUILD_REQUIRES = "setuptools>=77" "Cython>=3.0" "numpy>=2.0"
INSTALL = PYTHON=$(PYTHON) bash scripts/pip-install.sh

setup:            ## system + Python dependencies, editable install with compiled kernels
	@echo "make setup [1/3]: system packages (libsundials-dev, a C compiler, the Python headers) if missing"
	PYTHON=$(PYTHON) bash scripts/install-system-deps.sh
	@echo "make setup [2/3]: pip install -e '.[test,codegen]' (through uv where it can be had): downloads the Python"
	@echo "                  dependencies, then compiles the kernels and the CVODES wrapper, two at a time (~30 s)"
	$(INSTALL) $(BUILD_REQUIRES)
	$(INSTALL) --no-build-isolation -e ".[test,codegen]"
	@echo "make setup [3/3]: what was built"
	$(PYTHON) -m fwsens info

setup-dev:        ## after setup: the docs, lint and commonroad extras too (sphinx stack, ruff, mypy, build), as CI uses them
	$(INSTALL) --no-build-isolation -e ".[test,codegen,docs,lint,commonroad]"

generate:         ## re-derive every model into generated/ (byte-identical when nothing changed)
	$(PYTHON) -m codegen generate

build:            ## recompile the kernels and solvers in place after `make generate`
	$(PYTHON) setup.py -q build_ext --inplace

test:
	$(PYTHON) -m pytest -q

wheel:            ## dist/fwsens-*-manylinux_*.whl: the wheel with SUNDIALS' CVODES bundled by auditwheel (lint extra)
	PYTHON=$(PYTHON) bash scripts/wheel.sh dist

study:            ## reproduce the study into $(OUT)/
	$(PYTHON) -m fwsens study --out $(OUT) --force

bench:
	$(PYTHON) bench/bench_solvers.py
	$(PYTHON) bench/bench_sweeps.py
	$(PYTHON) bench/bench_adjoint.py
	$(PYTHON) bench/bench_work_precision.py
	$(PYTHON) bench/bench_figures.py
	$(PYTHON) bench/bench_cvodes_wrapper.py
	$(PYTHON) bench/bench_cvodes_batch.py
	$(PYTHON) bench/bench_identify.py
	$(PYTHON) bench/bench_optimize.py
	$(PYTHON) bench/bench_fmu.py
	$(PYTHON) bench/bench_targets.py  # last: every figure of issue 13 next to its target, with the load

latex:
	$(PYTHON) -m codegen latex

GENERATED_PATHS = generated/ fwsens/include/fwsens_kernel.h fwsens/kernel_api.pxd

check-generated:  ## CI: regenerating must not change generated/ or the seam rendered from the kernel table
	$(PYTHON) -m codegen generate
	git diff --exit-code -- $(GENERATED_PATHS)
	@test -z "$$(git status --porcelain -- $(GENERATED_PATHS))" || { git status --porcelain -- $(GENERATED_PATHS); echo "untracked or removed files in generated code"; exit 1; }

clean:
	rm -rf build *.egg-info fwsens/*.so fwsens/solvers/*.so generated/*/*.so fwsens/_core.c fwsens/solvers/_cvodes.c

.PHONY: docs
docs:             ## build the documentation into docs/_build/html (warnings are errors; installs the docs extra if missing)
	@$(PYTHON) -c "import sphinx, myst_nb, furo, numpydoc, ipykernel" 2>/dev/null || $(MAKE) setup-dev
	$(PYTHON) -m sphinx -W --keep-going -b html docs docs/_build/html
