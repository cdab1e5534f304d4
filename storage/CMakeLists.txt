add_library(mapfuse_storage
  src/sqlite.cpp
  src/migrations.cpp
  src/store.cpp
  src/history.cpp
  src/db_lock.cpp
  src/backup.cpp
  src/tokens.cpp
  src/trajectories.cpp
)
target_include_directories(mapfuse_storage PUBLIC include PRIVATE src)
target_link_libraries(mapfuse_storage PUBLIC mapfuse_core PRIVATE PkgConfig::SQLITE3 PkgConfig::ZSTD Threads::Threads)
