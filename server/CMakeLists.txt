# Beast is the slowest header to compile: only http_session.cpp includes it (listener.cpp and
# server.cpp include Asio alone); public headers include neither.
add_library(mapfuse_server
  src/config.cpp
  src/log.cpp
  src/shared_state.cpp
  src/listener.cpp
  src/http_session.cpp
  src/websocket_session.cpp
  src/event_stream_session.cpp
  src/server.cpp
)
target_include_directories(mapfuse_server PUBLIC include PRIVATE src)
target_compile_definitions(mapfuse_server PRIVATE MAPFUSE_VERSION="${PROJECT_VERSION}")
target_link_libraries(mapfuse_server PUBLIC mapfuse_api PRIVATE Boost::boost Boost::program_options Threads::Threads)

add_executable(mapfused src/main.cpp)
target_link_libraries(mapfused PRIVATE mapfuse_server)
