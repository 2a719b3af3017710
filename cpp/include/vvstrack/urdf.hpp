// The joint tree of a URDF document for the compiled core, for C++ users (Python builds it from
// Pinocchio's model instead). Needs tinyxml2; the target vvstrack::urdf exists when CMake finds it.
#pragma once

#include <string>
#include <vector>

#include "vvstrack/core.hpp"

namespace vvstrack {

/// A marker as a markers file gives it: a point of a link.
struct MarkerSpec {
  std::string name;
  std::string link;
  Vec3 position = Vec3::Zero();  ///< in the link frame [m]
};

/// The tree of a URDF document (XML text) with the floating base F_o at its root link, as Pinocchio
/// builds it: fixed joints merged into placements, joints in depth-first order with a link's child
/// joints in name order. Give it the XML the Python side edited (``ArticulatedModel.urdf_xml``: virtual
/// joints added, F_o as the root) to get the Python model's tree. Throws std::invalid_argument naming
/// the element at fault.
Model read_urdf(const std::string& xml, const std::vector<MarkerSpec>& markers);

/// The same from a file.
Model read_urdf_file(const std::string& path, const std::vector<MarkerSpec>& markers);

}  // namespace vvstrack
