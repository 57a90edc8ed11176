#include "cli/commands.hpp"

int main(int argc, char** argv) { return qlio::cli::run_main(argc, argv); }
