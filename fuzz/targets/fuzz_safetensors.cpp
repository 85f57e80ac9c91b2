// Fuzz target: the safetensors reader (reference/model/safetensors.hpp). Every accepted file must give readable
// tensors: f32()/i64()/bytes() of each listed tensor stay inside the buffer (ASan checks) or throw FormatError.
#include <cstdint>
#include <vector>

#include "model/error.hpp"
#include "model/safetensors.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  try {
    auto st = afg::ref::SafeTensors::from_bytes(std::vector<std::uint8_t>(data, data + size), "fuzz.safetensors");
    volatile float sink = 0;
    for (const auto& name : st.names()) {
      const auto& info = st.info(name);
      const std::uint8_t* b = st.bytes(info);
      if (info.end > info.begin) sink = sink + static_cast<float>(b[info.end - info.begin - 1]);
      try {
        const auto t = st.f32(name);
        if (t.numel() > 0) sink = sink + t.data[t.numel() - 1];
      } catch (const afg::ref::ModelError&) {
      }
      try {
        const auto v = st.i64(name);
        if (!v.empty()) sink = sink + static_cast<float>(v.back());
      } catch (const afg::ref::ModelError&) {
      }
    }
    (void)st.metadata();
  } catch (const afg::ref::ModelError&) {
  }
  return 0;
}
