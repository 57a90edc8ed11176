qlio_add_library(host)
target_link_libraries(qlio_host PUBLIC qlio::common Eigen3::Eigen)
