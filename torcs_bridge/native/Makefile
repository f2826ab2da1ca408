# Build of the batched env's native step (an XLA FFI handler; no TORCS code, no TORCS headers).
# torcs_bridge.install runs: make JAX_INCLUDE=<jax.ffi.include_dir()> BUILD_DIR=<out dir>
JAX_INCLUDE ?= include
BUILD_DIR ?= build
CXX ?= g++
CXXFLAGS ?= -O2 -g0
WARN = -Wall -Wextra

$(BUILD_DIR)/libwoa_step.so: woa_step.cc
	mkdir -p $(BUILD_DIR)
	$(CXX) $(CXXFLAGS) $(WARN) -std=c++17 -fPIC -shared \
		-isystem $(JAX_INCLUDE) -o $@ woa_step.cc

clean:
	rm -rf $(BUILD_DIR)

.PHONY: clean
