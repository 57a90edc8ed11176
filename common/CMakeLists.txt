qlio_add_library(common)
target_link_libraries(qlio_common PUBLIC Eigen3::Eigen)
