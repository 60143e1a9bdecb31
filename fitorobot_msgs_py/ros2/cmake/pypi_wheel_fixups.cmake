# The Jazzy wheels on PyPI export their rosidl_generator_py targets with the include
# directory of the Python they were built with (/opt/python/cp311-cp311/include/python3.11,
# the manylinux builder's); CMake refuses a target that names a path that does not exist.
# Point those targets at this machine's Python headers instead. On a normal Jazzy install
# (apt, source) the path exists and nothing changes.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)
function(fitorobot_fix_wheel_python_includes)
  foreach(pkg ${ARGN})
    set(tgt "${pkg}::${pkg}__rosidl_generator_py")
    if(TARGET ${tgt})
      get_target_property(dirs ${tgt} INTERFACE_INCLUDE_DIRECTORIES)
      set(fixed "")
      foreach(d ${dirs})
        if(EXISTS "${d}")
          list(APPEND fixed "${d}")
        else()
          list(APPEND fixed ${Python3_INCLUDE_DIRS})
        endif()
      endforeach()
      set_target_properties(${tgt} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${fixed}")
    endif()
  endforeach()
endfunction()
