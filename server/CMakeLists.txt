# Beast is the slowest header to compile: it stays in the few .cpp files of this folder.
add_library(mapfuse_server
  src/config.cpp
  src/listener.cpp
  src/http_session.cpp
  src/server.cpp
)
target_include_directories(mapfuse_server PUBLIC include PRIVATE src)
target_link_libraries(mapfuse_server PUBLIC mapfuse_api PRIVATE Boost::boost Boost::program_options Threads::Threads)

add_executable(mapfused src/main.cpp)
target_link_libraries(mapfused PRIVATE mapfuse_server)
