find_package(Boost 1.74 REQUIRED)  # Asio (header-only)
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(PCAP REQUIRED IMPORTED_TARGET libpcap)
qlio_add_library(link SEPARATE can_bus_client.cpp can_bus_server.cpp memory_can_bus.cpp socketcan_channel.cpp)
target_link_libraries(qlio_link PUBLIC qlio::common qlio::sim_link Boost::headers Threads::Threads
  PRIVATE fmt::fmt PkgConfig::PCAP)

# The link emulator daemon (its drivers, the bus server and the UART and SPI bridges, are in this library;
# the models it runs are sim_link's).
find_package(CLI11 REQUIRED)
add_executable(qlio-link tools/qlio_link_main.cpp)
qlio_set_target_options(qlio-link)
target_link_libraries(qlio-link PRIVATE qlio::link CLI11::CLI11 fmt::fmt)

# One ISO-TP message over SocketCAN in isotpsend/isotprecv formats (interop checks in the VM).
add_executable(qlio-isotp tools/qlio_isotp_main.cpp)
qlio_set_target_options(qlio-isotp)
target_link_libraries(qlio-isotp PRIVATE qlio::link CLI11::CLI11 fmt::fmt)
