# capwatch: the README's commands. Each installs what is missing first.
#
#   make demo    simulate a few scans, stitch, segment, score and track them; run capwatchd on the simulator
#                for 15 sped-up cycles as one room of a farm (its own broker and PostgreSQL, capwatch farm
#                printing the plan), then the harvest list and one history (SERVE=1: keep it running)
#   make test    build and run every test (SANITIZE=address,undefined or thread: with GCC's sanitizers)
#   make test-under-load / make fuzz / make soak   the same beside CPU hogs; libFuzzer; a simulated week
#   make bench   speed and accuracy figures (medians)
#   make bench-farm  50 rooms through one broker into one PostgreSQL, and the plan query at a year
#   make cross   build for the Jetson (aarch64) against a Debian 12 sysroot
#   make cross-test  run the unit tests of the cross build under qemu

# SANITIZE=address,undefined (or thread): the same targets, built with GCC's
# sanitizers into their own folder.
SANITIZE  ?=
ifneq ($(SANITIZE),)
BUILD     ?= build-san-$(subst $(comma),-,$(SANITIZE))
CMAKE_ARGS += -DCAPWATCH_SANITIZE=$(SANITIZE)
endif
BUILD     ?= build
CROSS     ?= build-aarch64
SYSROOT   ?= $(CURDIR)/build/sysroot-arm64
JOBS      ?= $(shell nproc)
DEMO      ?= $(CURDIR)/demo
DEMO_CYCLES ?= 15
SERVE     ?= 0
CMAKE_ARGS ?=
comma     := ,

.PHONY: all deps configure build demo test test-under-load fuzz soak bench bench-farm cross cross-deps cross-test clean

all: build

deps:
	@.ci/install-deps host lib

configure: deps
	@cmake -S . -B $(BUILD) -G Ninja -DCMAKE_BUILD_TYPE=Release -DCAPWATCH_WERROR=ON $(CMAKE_ARGS) > /dev/null

build: configure
	@cmake --build $(BUILD) -j $(JOBS)

demo: build
	@rm -rf $(DEMO)
	@echo "== simulating 3 scans of the bed (10 min apart) into $(DEMO)/capture"
	@$(BUILD)/capwatch simulate --out $(DEMO)/capture --scans 3 --start-h 36
	@echo
	@echo "== stitching and segmenting every scan into scan exports"
	@$(BUILD)/capwatch segment $(DEMO)/capture --out $(DEMO)/exports
	@echo
	@echo "== scoring the exports against the simulator's ground truth"
	@$(BUILD)/capwatch eval $(DEMO)/capture $(DEMO)/exports
	@$(BUILD)/capwatch stitch $(DEMO)/capture/scans/000001 --out $(DEMO)/mosaic/000001 > /dev/null
	@echo
	@echo "== replaying the scans through tracking into the growth database"
	@$(BUILD)/capwatch replay $(DEMO)/capture --db $(DEMO)/growth.db --export $(DEMO)/tracked
	@$(BUILD)/capwatch mushrooms --db $(DEMO)/growth.db --state ready | head -6
	@echo
	@sed 's|^  state_dir: .*|  state_dir: $(DEMO)/state|' config/demo.yaml > $(DEMO)/capwatchd.yaml
	@daemon/demo/farm-demo.sh $(BUILD) $(DEMO) $(DEMO_CYCLES)
	@echo
	@$(BUILD)/capwatch scans --db $(DEMO)/state/growth.db --last 5
	@echo
	@echo "== the harvest list, in the order along the rail"
	@$(BUILD)/capwatch harvest --db $(DEMO)/state/growth.db | tail -8
	@echo
	@id=$$($(BUILD)/capwatch harvest --db $(DEMO)/state/growth.db --csv | sed -n 2p | cut -d, -f1); \
	  [ -n "$$id" ] || id=$$($(BUILD)/capwatch mushrooms --db $(DEMO)/state/growth.db --csv | sed -n 2p | cut -d, -f1); \
	  echo "== mushroom $$id, scan by scan (build/capwatch history $$id --db $(DEMO)/state/growth.db)"; \
	  $(BUILD)/capwatch history $$id --db $(DEMO)/state/growth.db
	@echo
	@echo "== done. Look at:"
	@echo "   $(DEMO)/capture/scans/000001/08.rgb.png   a camera frame (and 08.depth.png, 0.1 mm units)"
	@echo "   $(DEMO)/exports/000001/overlay.jpg        every cap found, outlined, with its id"
	@echo "   $(DEMO)/exports/000001/scan.json          each cap's position, size, height, flatness"
	@echo "   $(DEMO)/mosaic/000001/mosaic.depth.png    the bed's heights seen straight from above"
	@echo "   $(DEMO)/state/                              the daemon's database and exports"
ifeq ($(SERVE),1)
	@echo
	@echo "== capwatchd keeps scanning; open http://127.0.0.1:8080/ (Ctrl-C stops it)"
	@$(BUILD)/capwatchd --config $(DEMO)/capwatchd.yaml
else
	@echo "   make demo SERVE=1                           keeps capwatchd running: the web page on http://127.0.0.1:8080/"
	@echo "   build/capwatch serve --db $(DEMO)/state/growth.db --export $(DEMO)/state/exports   the page without scanning"
endif

test: build
	@.ci/install-deps browser
	@cd $(BUILD) && ctest -j $(JOBS) --output-on-failure

# The whole suite with two CPU hogs beside it: slower, never red.
test-under-load: build
	@.ci/install-deps browser
	@tests/under-load.sh $(BUILD) $(JOBS) 2

# Each libFuzzer harness (tests/fuzz/) for FUZZ_SECONDS, built with clang.
FUZZ_SECONDS ?= 60
FUZZ_BUILD ?= build-fuzz
fuzz:
	@.ci/install-deps host lib fuzz
	@tests/fuzz/run.sh $(FUZZ_BUILD) $(FUZZ_SECONDS)

# A simulated week (1008 scans, 1.2 s apart) with faults switched in by
# SIGHUP: about 25 minutes. Not part of CI; the figures are in the README.
SOAK_ARGS ?= --cycles 1008
soak: build
	@/usr/bin/python3 tests/soak/soak.py $(BUILD) $(SOAK_ARGS)

# A year-sized database (52,560 scans) and a simulated day of capwatchd
# (144 cycles) take about half an hour together; BENCH_ARGS overrides them.
BENCH_ARGS ?= --simulate-128 --db-scans 52560 --daemon-cycles 144
bench: build
	@$(BUILD)/capwatch-bench $(BENCH_ARGS)
	@tests/web/page-test.sh $(BUILD) --report || true

# 50 rooms of ~300 caps through one broker into one PostgreSQL, and the
# harvest plan over a year of data (FARM_ARGS: rooms, farm hours, caps).
FARM_ARGS ?= 50 6 300
bench-farm: build
	@daemon/bench/farm-bench.sh $(BUILD) $(FARM_ARGS)

cross-deps:
	@.ci/install-deps host lib cross
	@cross/make-sysroot.sh $(SYSROOT)

cross: cross-deps
	@cmake -S . -B $(CROSS) -G Ninja -DCMAKE_BUILD_TYPE=Release -DCAPWATCH_WERROR=ON \
	  -DCMAKE_TOOLCHAIN_FILE=$(CURDIR)/cross/aarch64-linux-gnu.cmake -DCAPWATCH_SYSROOT=$(SYSROOT) > /dev/null
	@cmake --build $(CROSS) -j $(JOBS)
	@file $(CROSS)/capwatch
	@cd $(CROSS) && cpack -G DEB > /dev/null && for deb in capwatch_*_arm64.deb; do \
	  echo "$$deb: $$(dpkg-deb -f $$deb Architecture), $$(dpkg-deb -c $$deb | wc -l) entries"; done

cross-test: cross
	@cd $(CROSS) && ctest -j $(JOBS) --output-on-failure --timeout 900

clean:
	rm -rf $(BUILD) $(CROSS) $(DEMO)
