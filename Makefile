# rwbike: the README's commands. `make test` and `make demo` run `make setup` first when
# it has not run (or when the pins or package manifests changed since).
SHELL := /bin/bash
STAMP := install/.rwbike-setup-done
SETUP_INPUTS := requirements.txt colcon.meta scripts/setup.sh \
	$(wildcard src/*/setup.py src/*/setup.cfg src/*/package.xml \
	src/rwbike_bringup/config/*.yaml src/rwbike_bringup/sweeps/*.yaml \
	src/rwbike_bringup/launch/*.py src/rwbike_bringup/layouts/*)
RUN := bash scripts/ws.sh

.PHONY: setup test demo bench lint clean

setup: $(STAMP)

$(STAMP): $(SETUP_INPUTS)
	bash scripts/setup.sh
	@touch $@

## test: the whole test suite (unit, property, node and system tests)
test: $(STAMP)
	$(RUN) python -m pytest tests $(PYTEST_ARGS)

## demo: the paper's study, reproduced
demo: $(STAMP)
	$(RUN) rwbike demo $(DEMO_ARGS)

## bench: timing figures (printed, never asserted)
bench: $(STAMP)
	$(RUN) python -m rwbike_bringup.bench $(BENCH_ARGS)

lint: $(STAMP)
	$(RUN) ruff check src tests

clean:
	rm -rf build install log
