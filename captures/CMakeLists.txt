# Capture analysis (qlio capture analyze/compare): reassembly, decoding and bit accounting of the
# links' captures; captures/qlio.lua is the Wireshark dissector of the same formats.
qlio_add_library(captures)
target_link_libraries(qlio_captures PUBLIC qlio::link qlio::protocol qlio::sim_link
  nlohmann_json::nlohmann_json PRIVATE fmt::fmt)
