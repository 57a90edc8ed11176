qlio_add_library(host)
target_link_libraries(qlio_host PUBLIC qlio::common qlio::protocol Eigen3::Eigen PRIVATE fmt::fmt)
