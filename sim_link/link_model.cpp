#include "sim_link/link_model.hpp"
