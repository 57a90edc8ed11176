# One GoogleTest binary per architecture folder: tests/<folder>/*.cpp -> test_<folder>.
#   qlio_add_test_binary(<folder> [SERIAL <gtest filter>] [libraries...])
# SERIAL names the tests that measure real time (pacing, bus timing, HIL latency): ctest runs them
# alone (RUN_SERIAL) so that a parallel CPU-heavy test cannot stretch what they measure, and labels
# them <folder>_realtime (one label: gtest_discover_tests does not pass lists; `ctest -L realtime`
# matches it), which scripts/test.sh gives up to three tries: a loaded CI machine can hold a
# process off the CPU for longer than a tolerance, while a wrong model fails every try.
function(qlio_add_test_binary folder)
  cmake_parse_arguments(ARG "" "SERIAL" "" ${ARGN})
  file(GLOB _sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${folder}/*.cpp)
  add_executable(test_${folder} ${_sources})
  qlio_set_target_options(test_${folder})
  target_link_libraries(test_${folder} PRIVATE qlio::${folder} GTest::gtest GTest::gmock GTest::gtest_main
    ${ARG_UNPARSED_ARGUMENTS})
  target_compile_definitions(test_${folder} PRIVATE
    QLIO_SOURCE_DIR="${PROJECT_SOURCE_DIR}" QLIO_BINARY_DIR="${PROJECT_BINARY_DIR}")
  if(ARG_SERIAL)
    gtest_discover_tests(test_${folder} DISCOVERY_TIMEOUT 60 TEST_FILTER "-${ARG_SERIAL}"
      PROPERTIES LABELS ${folder})
    gtest_discover_tests(test_${folder} DISCOVERY_TIMEOUT 60 TEST_FILTER "${ARG_SERIAL}"
      PROPERTIES LABELS ${folder}_realtime RUN_SERIAL TRUE)
  else()
    gtest_discover_tests(test_${folder} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS ${folder})
  endif()
endfunction()

qlio_add_test_binary(common)
qlio_add_test_binary(dataset RosBag::RosBag)
qlio_add_test_binary(protocol)
qlio_add_test_binary(sim_link)
qlio_add_test_binary(link  # capture tests encode real QLIO messages
  SERIAL "CanBusServerTest.*:CanBusClientTest.*:SpiTransport.*:SpiTransportPacing.*:UartTransport.*:UartTransportPacing.*:UartBridge.*:*CanBusIsoTp.*:*UartBridgePacing.*:*SpiBridge.*:*SpiBridgePacing.*:CanBusOneModelTwoClocks.*:CanBusIsoTpTimers.*:*TransportSuite.*:*CanChannelSuite.*"
  qlio::protocol)
qlio_add_test_binary(coprocessor qlio::dataset qlio::host)  # the wired-node tests run a real host
qlio_add_test_binary(host qlio::dataset)
qlio_add_test_binary(pipeline qlio::dataset)
qlio_add_test_binary(daemons SERIAL "*" qlio::dataset)
add_dependencies(test_daemons qlio-coprocessor qlio-host)  # the executables' tests run them
qlio_add_test_binary(captures qlio::daemons)  # the daemons' ISO-TP configuration sends the test traffic
qlio_add_test_binary(cli SERIAL "*RunHil*" qlio::link qlio::daemons)  # daemons: capture test traffic
add_dependencies(test_cli qlio qlio-link qlio-coprocessor qlio-host)  # qlio run --hil runs them
