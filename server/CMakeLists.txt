# Beast and OpenSSL are the slowest headers to compile: only the session files include them
# (http_session, websocket_session, event_stream_session via stream_types.h; tls.cpp has Asio's SSL
# context); listener.cpp and server.cpp include Asio alone; public headers include neither.
add_library(mapfuse_server
  src/config.cpp
  src/log.cpp
  src/shared_state.cpp
  src/listener.cpp
  src/http_session.cpp
  src/websocket_session.cpp
  src/event_stream_session.cpp
  src/server.cpp
  src/token_command.cpp
  src/backup_command.cpp
  src/connection_limits.cpp
  src/tls.cpp
)
target_include_directories(mapfuse_server PUBLIC include PRIVATE src)
target_compile_definitions(mapfuse_server PRIVATE MAPFUSE_VERSION="${PROJECT_VERSION}")
target_link_libraries(mapfuse_server PUBLIC mapfuse_api PRIVATE Boost::boost Boost::program_options Threads::Threads
  OpenSSL::SSL OpenSSL::Crypto)  # HTTPS and WSS (--tls-cert/--tls-key), inside server/src only

# jemalloc (Debian libjemalloc-dev) as the server's allocator: an octree is millions of 16-byte nodes
# and 64-byte child arrays, which glibc's malloc pads to 32 and 80 bytes (a map cost 98 B per leaf;
# with jemalloc's size classes 58), and imports run about 1.8x faster (docs/performance.md, memory_bench).
# Linked into the executable alone, so libraries and the sanitizer/fuzz builds keep the system malloc.
pkg_check_modules(JEMALLOC REQUIRED IMPORTED_TARGET jemalloc)
add_executable(mapfused src/main.cpp)
target_link_libraries(mapfused PRIVATE mapfuse_server PkgConfig::JEMALLOC)
