# ms3l: two commands do all the set-up on a fresh Debian machine.
#   make demo   the main job: the simulated robot learning through the process set (scripts/demo.sh)
#   make test   the whole test suite (what CI runs)
#   make experiment [PRESET=quick|paper-cpu|code|paper] [SEEDS=n]   the paper's protocol in the simulator, with its report
# Both install what is missing (Debian packages, the .venv with torch==2.13.0) and build once,
# in one profile (release), so the heavy C++ crates (libtorch, OpenCV) are compiled a single time.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := demo

TORCH_VERSION := 2.13.0
DEB_PACKAGES  := libopencv-dev clang libclang-dev pkg-config python3-venv libudev-dev openssl
VENV          := $(CURDIR)/.venv
SUDO          := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
CARGO_FLAGS   := --release --locked --workspace

# tch-rs finds libtorch through the venv's python (torch-sys runs `python` when VIRTUAL_ENV is set).
export VIRTUAL_ENV := $(VENV)
export PATH := $(VENV)/bin:$(HOME)/.cargo/bin:$(PATH)
export LIBTORCH_USE_PYTORCH := 1

.PHONY: demo test stress fuzz faults soak build bootstrap deb venv ros2-venv fleet-venv lint check-links bench bench-ipc doctor experiment clean

demo: build
	scripts/demo.sh

test: build ros2-venv fleet-venv
	cargo fmt --all -- --check
	cargo clippy $(CARGO_FLAGS) --all-targets -- -D warnings
	cargo test $(CARGO_FLAGS)
	scripts/check-links.sh target/release

# The system suite STRESS_RUNS times back to back with two busy loops beside it, then a table of
# passes per test (target/stress/table.md); fails if any test failed once (docs/reliability.md).
STRESS_RUNS ?= 5
stress: build ros2-venv fleet-venv
	scripts/stress.sh $(STRESS_RUNS) 2

# The property tests (bad bytes and files never panic; good data survives garbage) with far more
# cases than `make test` runs (256 each): FUZZ_CASES=n to change.
FUZZ_CASES ?= 20000
fuzz: build
	PROPTEST_CASES=$(FUZZ_CASES) cargo test $(CARGO_FLAGS) --lib -- properties

# The fault suites on the running sets (each process kind killed and hung, on the simulator set and
# on the robot set over the device emulators; a trainer killed mid-training; a full disk), the
# property tests with 2,000 cases each and a 10-minute soak; writes docs/faults.md with what was
# measured (within 45 min on a 2-core machine).
faults: build
	scripts/faults.sh

# The simulator set for 30 min (MS3L_SOAK_S to change): fails if a process restarts, stalls, or
# grows its resident memory by 64 MiB or its descriptors by 16 after a 2-minute warm-up.
soak: build
	scripts/faults.sh soak

# libtorch only in the binaries that run a net (readelf -d of each built binary).
check-links: build
	scripts/check-links.sh target/release

build: bootstrap
	cargo build $(CARGO_FLAGS) --bins

bootstrap: deb venv

# Debian packages: only what is missing, so a second run asks apt nothing.
deb:
	@missing=""; for p in $(DEB_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  $(SUDO) apt-get update -qq; \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi
	@command -v cargo >/dev/null || { echo "cargo not found: install Rust >= 1.89 (https://rustup.rs)"; exit 1; }

# The stamp names what is installed, so adding a package re-runs pip once on existing machines.
# mcap: the tests read recordings with the Python reader, as a user of the datasets would.
VENV_STAMP := $(VENV)/.torch-$(TORCH_VERSION)-mcap

venv: $(VENV_STAMP)

$(VENV_STAMP):
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check torch==$(TORCH_VERSION) numpy safetensors mcap
	touch $@

# Real ROS 2 for the bridge's tests, pinned, in a venv of its own (no ROS install): rclpy on Fast DDS
# (the Kilted wheels), Eclipse Cyclone DDS as a second DDS, and rosbags to read exported bags.
ROS2_VENV     := $(CURDIR)/.venv-ros2
ROS2_PACKAGES := ros-rclpy==9.1.2 ros-rmw-fastrtps-cpp==9.3.3 ros-std-msgs==5.5.1 ros-sensor-msgs==5.5.1 \
                 ros-nav-msgs==5.5.1 ros-geometry-msgs==5.5.1 ros-diagnostic-msgs==5.5.1 \
                 ros-rosgraph-msgs==2.3.0 cyclonedds==11.0.1 rosbags==0.11.9
ROS2_STAMP    := $(ROS2_VENV)/.kilted-9.1.2-cyclone-11.0.1-rosbags-0.11.9

ros2-venv: $(ROS2_STAMP)

$(ROS2_STAMP):
	python3 -m venv $(ROS2_VENV)
	$(ROS2_VENV)/bin/pip install --quiet --disable-pip-version-check $(ROS2_PACKAGES)
	touch $@

# An S3 server with IAM policy enforcement for the off-board tests (moto in server mode), pinned.
FLEET_VENV     := $(CURDIR)/.venv-fleet
FLEET_PACKAGES := moto[server]==5.2.5
FLEET_STAMP    := $(FLEET_VENV)/.moto-5.2.5

fleet-venv: $(FLEET_STAMP)

$(FLEET_STAMP):
	python3 -m venv $(FLEET_VENV)
	$(FLEET_VENV)/bin/pip install --quiet --disable-pip-version-check "$(FLEET_PACKAGES)"
	touch $@

lint:
	cargo fmt --all -- --check
	cargo clippy $(CARGO_FLAGS) --all-targets -- -D warnings

bench-ipc: build
	./target/release/ms3l bench ipc

# The benchmarks, each a ratio against a baseline measured in the same run (kept out of the demo):
# sim, ipc, inference, training, recorder and end-to-end latency into BENCHMARKS.md.
bench: build
	./target/release/ms3l bench all --report BENCHMARKS.md

doctor: build
	./target/release/ms3l doctor

# The paper's protocol in the simulator with its report (resumes an interrupted run in the same folder).
PRESET ?= quick
SEEDS ?= 2
experiment: build
	./target/release/ms3l experiment --preset $(PRESET) --seeds $(SEEDS) --out runs/experiment-$(PRESET)

clean:
	cargo clean
