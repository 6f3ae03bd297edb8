// Catch2 v2 runner; written out because Catch2WithMain is not dependable on
// the Ubuntu 22.04 / JetPack package.
#define CATCH_CONFIG_RUNNER
#include <catch2/catch.hpp>

int main(int argc, char* argv[]) { return Catch::Session().run(argc, argv); }
