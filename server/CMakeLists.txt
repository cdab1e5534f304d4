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

add_executable(mapfused src/main.cpp)
target_link_libraries(mapfused PRIVATE mapfuse_server)
