// libFuzzer target: decode arbitrary bytes under a few QuantizerParams; a successful decode must
// re-encode consistently (fuzz/decode_fuzz_body.hpp). Build: scripts/fuzz.sh.

#include <cstdio>
#include <cstdlib>

#include "fuzz/decode_fuzz_body.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string failure = qlio::protocol::fuzz::check_input_all(std::span(data, size));
  if (!failure.empty()) {
    std::fprintf(stderr, "decode fuzz property broken: %s\n", failure.c_str());
    std::abort();
  }
  return 0;
}
