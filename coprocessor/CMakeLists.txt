qlio_add_library(coprocessor)
target_link_libraries(qlio_coprocessor PUBLIC qlio::common Eigen3::Eigen PRIVATE OpenMP::OpenMP_CXX)
