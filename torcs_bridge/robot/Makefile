# Build of the woa_scr robot module (GPL-2.0-or-later, see COPYING).
# torcs_bridge.install runs: make TORCS_INCLUDE=<headers> BUILD_DIR=<out dir>
TORCS_INCLUDE ?= $(HOME)/.cache/woa-jax/torcs/include
TORCS_LIB ?= /usr/lib/x86_64-linux-gnu/torcs/lib
BUILD_DIR ?= build
CXX ?= g++
CXXFLAGS ?= -O2 -g0
WARN = -Wall -Wextra -Wno-unused-parameter -Wno-deprecated-copy
INCLUDES = -I$(TORCS_INCLUDE) -I$(TORCS_INCLUDE)/tmath
SRCS = woa_scr.cpp scr_proto.cpp rangefinder.cpp
HDRS = scr_proto.h rangefinder.h

all: $(BUILD_DIR)/woa_scr.so $(BUILD_DIR)/proto_check

$(BUILD_DIR)/woa_scr.so: $(SRCS) $(HDRS)
	mkdir -p $(BUILD_DIR)
	$(CXX) $(CXXFLAGS) $(WARN) -std=c++14 -fPIC -shared $(INCLUDES) -o $@ $(SRCS) \
		-L$(TORCS_LIB) -Wl,-rpath,$(TORCS_LIB) -lrobottools -ltgf

# A stand-alone driver of the datagram parsers, for the fuzz tests (no TORCS needed).
$(BUILD_DIR)/proto_check: proto_check.cpp scr_proto.cpp scr_proto.h
	mkdir -p $(BUILD_DIR)
	$(CXX) $(CXXFLAGS) $(WARN) -std=c++14 -o $@ proto_check.cpp scr_proto.cpp

clean:
	rm -rf $(BUILD_DIR)

.PHONY: all clean
