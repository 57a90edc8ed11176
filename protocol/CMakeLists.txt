qlio_add_library(protocol)
target_link_libraries(qlio_protocol PUBLIC qlio::common Eigen3::Eigen)
# Draco (Debian libdraco-dev) for the OS-draco(8) scan codec; its headers are in /usr/include.
find_package(PkgConfig REQUIRED)
pkg_check_modules(DRACO REQUIRED IMPORTED_TARGET draco)
target_link_libraries(qlio_protocol PRIVATE PkgConfig::DRACO fmt::fmt)
