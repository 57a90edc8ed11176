qlio_add_library(sim_link)
target_link_libraries(qlio_sim_link PUBLIC qlio::common)
