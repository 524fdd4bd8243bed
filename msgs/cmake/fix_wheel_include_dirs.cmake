# The ROS 2 wheels on PyPI export their *__rosidl_generator_py targets with the include
# directories of the wheel builder (e.g. /opt/python/cp311-cp311/include/python3.11 and its
# NumPy). CMake's generate step rejects non-existent INTERFACE_INCLUDE_DIRECTORIES, so at the
# end of configure we replace the missing ones, for this build only, by this interpreter's
# Python and NumPy include directories. Installed files are left untouched.

function(_spm_fix_wheel_include_dirs)
  get_property(_targets DIRECTORY "${CMAKE_SOURCE_DIR}" PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _dirs)
      continue()
    endif()
    set(_kept "")
    set(_missing FALSE)
    foreach(_dir IN LISTS _dirs)
      if(_dir MATCHES "^\\$<" OR EXISTS "${_dir}")
        list(APPEND _kept "${_dir}")
      else()
        set(_missing TRUE)
      endif()
    endforeach()
    if(_missing)
      list(APPEND _kept ${Python3_INCLUDE_DIRS} ${_spm_numpy_include})
      list(REMOVE_DUPLICATES _kept)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
      message(STATUS "spm_msgs: replaced missing include dirs of ${_target}")
    endif()
  endforeach()
endfunction()

find_package(Python3 REQUIRED COMPONENTS Interpreter Development)
execute_process(
  COMMAND "${Python3_EXECUTABLE}" -c "import numpy; print(numpy.get_include())"
  OUTPUT_VARIABLE _spm_numpy_include OUTPUT_STRIP_TRAILING_WHITESPACE)
cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _spm_fix_wheel_include_dirs)
