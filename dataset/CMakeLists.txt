qlio_add_library(dataset SEPARATE bag_source.cpp)
target_link_libraries(qlio_dataset
  PUBLIC qlio::common Eigen3::Eigen
  PUBLIC yaml-cpp fmt::fmt
  PRIVATE RosBag::RosBag)
target_compile_definitions(qlio_dataset PRIVATE QLIO_DEFAULT_CONFIG_DIR="${PROJECT_SOURCE_DIR}/config")
