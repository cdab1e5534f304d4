# The web viewer's tests (node:test): the MFD1 decoder against a real mapfused, and the page in
# headless Chromium driven by playwright-core. They need node and web/node_modules (tools/dev.sh test
# installs both); without node the tests are still registered and fail, never skip.
find_program(MAPFUSE_NODE node)
set(viewer_env
  "MAPFUSED=$<TARGET_FILE:mapfused>"
  "MAPFUSE_WEB_ROOT=${CMAKE_SOURCE_DIR}/web")
foreach(name Decoder Browser)
  if(name STREQUAL "Decoder")
    set(file mfd1.test.mjs)
  else()
    set(file viewer.test.mjs)
  endif()
  if(MAPFUSE_NODE)
    add_test(NAME Viewer${name}
      COMMAND ${MAPFUSE_NODE} --test --test-reporter=spec ${CMAKE_CURRENT_SOURCE_DIR}/${file})
  else()
    add_test(NAME Viewer${name} COMMAND sh -c "echo 'node not found at configure time: run bash tools/dev.sh test' >&2; exit 1")
  endif()
  set_tests_properties(Viewer${name} PROPERTIES ENVIRONMENT "${viewer_env}" TIMEOUT 900)
endforeach()
