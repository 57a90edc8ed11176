qlio_add_library(coprocessor SEPARATE local_map.cpp)
target_link_libraries(qlio_coprocessor PUBLIC qlio::common qlio::protocol Eigen3::Eigen PRIVATE OpenMP::OpenMP_CXX fmt::fmt)
