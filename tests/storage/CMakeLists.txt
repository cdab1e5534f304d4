mapfuse_test(storage_test store_test.cpp operations_test.cpp history_test.cpp)
# sqlite3 and zstd directly: the tests inspect and damage database files and build raw zstd frames.
target_link_libraries(storage_test PRIVATE mapfuse_storage PkgConfig::SQLITE3 PkgConfig::ZSTD)
