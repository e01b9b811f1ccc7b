cmake_minimum_required(VERSION 3.16)
project(ehs_device C)

# Portable C99: what a microcontroller's toolchain compiles. Warnings are errors here so that
# the code stays clean for compilers stricter than this one.
set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
add_compile_options(-Wall -Wextra -Wpedantic -Wconversion -Werror)

# The core a firmware links (static), and the same as a shared library for the simulated
# device that answers its hooks from the plant model (ehs_plant_sim/c_device.py, ctypes).
set(CORE src/sha256.c src/device.c)
add_library(ehs_device_static STATIC ${CORE})
add_library(ehs_device SHARED ${CORE})
foreach(t ehs_device_static ehs_device)
  target_include_directories(${t} PUBLIC
    $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:include>)
  target_link_libraries(${t} PRIVATE m)
endforeach()
set_target_properties(ehs_device_static PROPERTIES POSITION_INDEPENDENT_CODE ON)

add_executable(ehs_device_posix examples/posix_device.c)
target_link_libraries(ehs_device_posix PRIVATE ehs_device_static m)

install(TARGETS ehs_device ehs_device_static LIBRARY DESTINATION lib ARCHIVE DESTINATION lib)
install(TARGETS ehs_device_posix RUNTIME DESTINATION lib/${PROJECT_NAME})
install(DIRECTORY include/ DESTINATION include)
install(FILES package.xml DESTINATION share/${PROJECT_NAME})
