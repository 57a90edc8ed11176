qlio_add_library(protocol)
target_link_libraries(qlio_protocol PUBLIC qlio::common Eigen3::Eigen)
