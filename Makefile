# Every documented command. openusd 0.8 declares rustc 1.96 but builds on
# 1.95, so cargo is always called with --ignore-rust-version here.
CARGO_FLAGS := --release --ignore-rust-version
PYTHON ?= python3
VENV := .venv

.PHONY: demo test lint bench build venv browser clean fuzz validate validate-anchors validate-blink-anchors validate-stress

build:
	cargo build $(CARGO_FLAGS)

# Writes the built-in sample into ./fdls-demo, solves it, reports accuracy.
demo:
	cargo run $(CARGO_FLAGS) --bin fdls -- demo --out fdls-demo

# The reference side of the tests: Pixar's usd-core and scipy, in .venv.
venv: $(VENV)/.installed
$(VENV)/.installed: tests/requirements.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --disable-pip-version-check -r tests/requirements.txt
	touch $@

# Headless Chromium checks the QC report page: Debian's package, installed
# when missing (as root); without it the browser check is skipped outside CI.
browser:
	@test -x /usr/bin/chromium || { command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ] && \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
	  echo "chromium is not installed: the QC report's browser check will be skipped"

# The benchmarks and examples are not tests, but must keep building.
test: venv browser
	cargo bench --ignore-rust-version --no-run
	cargo build $(CARGO_FLAGS) --examples
	FDLS_PYTHON=$(abspath $(VENV))/bin/python cargo test $(CARGO_FLAGS)

# Every lint, warnings as errors (CI runs this after the tests).
lint:
	cargo clippy --ignore-rust-version --all-targets -- -D warnings
	cargo fmt --check
	RUSTDOCFLAGS="-D warnings" cargo doc --ignore-rust-version --no-deps
	@# The GPU build needs the CUDA toolkit; where it is installed, it must compile too.
	@if command -v nvcc >/dev/null; then cargo check --ignore-rust-version --features cuda --all-targets; \
	  else echo "no CUDA toolkit (nvcc): cargo check --features cuda skipped"; fi

# Benchmarks print fdls's figures next to the reference implementations
# measured in the same run: scipy (matching solve), PyTorch CPU (training; a
# large download, installed once into .venv-bench), PyAlembic-written archives.
bench: venv $(VENV)-bench/.installed
	FDLS_PYTHON=$(abspath $(VENV))/bin/python FDLS_TORCH_PYTHON=$(abspath $(VENV))-bench/bin/python cargo bench --ignore-rust-version

# Accuracy on the ICT sample's shots and on real-like shots made from it
# (benches/variants.py: other identities, mirrored, time-warped, 24 fps), for
# choosing settings that hold beyond the shared shots. Needs ../shared, so
# not a test:
#   make validate MODEL=<model dir> [SOLVE_FLAGS="--prior-weight 30"]
SHARED ?= ../shared/ict-face
VARIANTS := target/variants
validate: venv build
	@test -n "$(MODEL)" || { echo "usage: make validate MODEL=<model dir> [SOLVE_FLAGS=...]"; exit 2; }
	@test -f $(VARIANTS)/.generated-3 || { $(VENV)/bin/python benches/variants.py generate --shared $(SHARED) --out $(VARIANTS) && touch $(VARIANTS)/.generated-3; }
	$(VENV)/bin/python benches/variants.py evaluate --dir $(VARIANTS) --shared $(SHARED) --model $(MODEL) -- $(SOLVE_FLAGS)

# The artist loop with the truth as the artist's eye: the report's suggested
# anchor frames given their truth weights, on the shared shots and variants
# (the README's anchor figures):  make validate-anchors MODEL=<model dir> [COUNT=1]
COUNT ?= 1
validate-anchors: venv build
	@test -n "$(MODEL)" || { echo "usage: make validate-anchors MODEL=<model dir> [COUNT=1]"; exit 2; }
	@test -f $(VARIANTS)/.generated-3 || { $(VENV)/bin/python benches/variants.py generate --shared $(SHARED) --out $(VARIANTS) && touch $(VARIANTS)/.generated-3; }
	$(VENV)/bin/python benches/variants.py anchors --dir $(VARIANTS) --shared $(SHARED) --model $(MODEL) --count $(COUNT)

# The README's blink recipe: anchors at each shot's two weakest-read blinks,
# whole-face and partial (the README's partial-anchor figures):
#   make validate-blink-anchors MODEL=<model dir> [BLINKS=2]
BLINKS ?= 2
validate-blink-anchors: venv build
	@test -n "$(MODEL)" || { echo "usage: make validate-blink-anchors MODEL=<model dir> [BLINKS=2]"; exit 2; }
	@test -f $(VARIANTS)/.generated-3 || { $(VENV)/bin/python benches/variants.py generate --shared $(SHARED) --out $(VARIANTS) && touch $(VARIANTS)/.generated-3; }
	$(VENV)/bin/python benches/variants.py blink-anchors --dir $(VARIANTS) --shared $(SHARED) --model $(MODEL) --count $(BLINKS)

# How the default solve degrades as the capture gets worse, one way at a
# time (jitter, head wander, mask shift, the actor's shapes, strength,
# occlusions), against the matching solve:  make validate-stress MODEL=<model dir>
validate-stress: venv build
	@test -n "$(MODEL)" || { echo "usage: make validate-stress MODEL=<model dir>"; exit 2; }
	$(VENV)/bin/python benches/variants.py stress --dir $(VARIANTS) --shared $(SHARED) --model $(MODEL)

$(VENV)-bench/.installed:
	$(PYTHON) -m venv $(VENV)-bench
	$(VENV)-bench/bin/python -m pip install -q --disable-pip-version-check torch numpy
	touch $@

# Ten minutes of coverage-guided fuzzing of each reader: Alembic (Ogawa), C3D,
# TRC, the USD readers (usda/usdc through openusd), the TOML files and the
# model loader (see fuzz/README.md).
fuzz:
	fuzz/run.sh ogawa 600
	fuzz/run.sh c3d 600
	fuzz/run.sh trc 600
	fuzz/run.sh usd 600
	fuzz/run.sh config 600
	fuzz/run.sh model 600

clean:
	cargo clean
	rm -rf $(VENV) $(VENV)-bench fdls-demo
