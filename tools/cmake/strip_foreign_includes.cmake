# Passed as -DCMAKE_PROJECT_INCLUDE=... by tools/build_interfaces.sh when a rosidl package is
# built against the ROS wheels from the package index.
#
# Why: the wheels' exported CMake targets (e.g. geometry_msgs__rosidl_generator_py) carry include
# directories of the machine that built them (/opt/python/cpXY-cpXY/...). Those paths do not exist
# here, and CMake's generate step fails on a missing INTERFACE_INCLUDE_DIRECTORIES entry. At the
# end of the top-level directory's configuration (deferred, so every find_package has run), drop
# such entries from every imported target. The package's own CMakeLists.txt stays unmodified.

set(POSE_INTERP_FOREIGN_INCLUDE_REGEX "^/opt/python/" CACHE STRING
  "Include directories of imported targets that match this regex are removed")

function(pose_interp_strip_foreign_includes)
  get_property(imported_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  set(stripped 0)
  foreach(target IN LISTS imported_targets)
    get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT dirs)
      continue()
    endif()
    set(kept "")
    set(changed FALSE)
    foreach(dir IN LISTS dirs)
      if(dir MATCHES "${POSE_INTERP_FOREIGN_INCLUDE_REGEX}")
        set(changed TRUE)
      else()
        list(APPEND kept "${dir}")
      endif()
    endforeach()
    if(changed)
      set_property(TARGET ${target} PROPERTY INTERFACE_INCLUDE_DIRECTORIES "${kept}")
      math(EXPR stripped "${stripped} + 1")
    endif()
  endforeach()
  message(STATUS "pose_interp: removed foreign include directories from ${stripped} imported targets")
endfunction()

cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL pose_interp_strip_foreign_includes)
