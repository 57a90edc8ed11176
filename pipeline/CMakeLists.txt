qlio_add_library(pipeline)
target_link_libraries(qlio_pipeline PUBLIC qlio::common qlio::protocol qlio::sim_link qlio::coprocessor qlio::host qlio::dataset Eigen3::Eigen PRIVATE yaml-cpp)
