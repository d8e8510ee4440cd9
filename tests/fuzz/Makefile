# Builds the libFuzzer targets; scripts/fuzz.sh runs it (make -f tests/fuzz/Makefile
# ROOT=<repo> BUILD=<folder>). Only the sources the targets need are compiled, with
# clang's fuzzer, address and undefined-behaviour sanitizers; -MMD keeps rebuilds
# incremental.
ROOT ?= .
BUILD ?= $(ROOT)/build-fuzz
CXX := clang++
SAN := -fsanitize=address,undefined -fno-sanitize-recover=all
CXXFLAGS := -std=c++20 -g -O1 -fno-omit-frame-pointer $(SAN) -ffp-contract=off \
            -I$(ROOT) -I$(BUILD)/generated -DDEMPACK_SOURCE_DIR='"$(abspath $(ROOT))"' -MMD -MP

TARGETS := fuzz_scene fuzz_csv fuzz_checkpoint
LIB_scene := runtime/scene runtime/units
LIB_checkpoint := runtime/checkpoint

all: $(addprefix $(BUILD)/,$(TARGETS))

# Library sources: instrumented for coverage, no libFuzzer main.
$(BUILD)/obj/%.o: $(ROOT)/%.cpp $(BUILD)/generated/dempack_build_info.hpp
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -fsanitize=fuzzer-no-link -c $< -o $@

$(BUILD)/fuzz_scene: $(BUILD)/obj/tests/fuzz/fuzz_scene.o $(patsubst %,$(BUILD)/obj/%.o,$(LIB_scene))
	$(CXX) $(SAN) -fsanitize=fuzzer $^ -o $@
$(BUILD)/fuzz_csv: $(BUILD)/obj/tests/fuzz/fuzz_csv.o $(patsubst %,$(BUILD)/obj/%.o,$(LIB_scene))
	$(CXX) $(SAN) -fsanitize=fuzzer $^ -o $@
$(BUILD)/fuzz_checkpoint: $(BUILD)/obj/tests/fuzz/fuzz_checkpoint.o $(patsubst %,$(BUILD)/obj/%.o,$(LIB_checkpoint))
	$(CXX) $(SAN) -fsanitize=fuzzer $^ -o $@

-include $(shell find $(BUILD)/obj -name '*.d' 2>/dev/null)

.PHONY: all
