// URDF -> the core's joint tree (tinyxml2), with Pinocchio's conventions: rpy = Rz(y) Ry(p) Rx(r),
// fixed joints merged, depth-first joint order with a link's child joints sorted by name.
#include "vvstrack/urdf.hpp"

#include <tinyxml2.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>
#include <stdexcept>

namespace vvstrack {

namespace {

struct UrdfJoint {
  std::string name, type, parent, child;
  Mat3 rotation = Mat3::Identity();
  Vec3 translation = Vec3::Zero();
  Vec3 axis = Vec3::UnitX();
  double lower = 0.0, upper = 0.0;
  std::string mimic;  ///< the joint a <mimic> follows, empty for none
  double scaling = 1.0, offset = 0.0;
};

Vec3 triple(const char* text, const std::string& where, const Vec3& fallback) {
  if (text == nullptr) return fallback;
  std::istringstream stream(text);
  Vec3 v;
  if (!(stream >> v.x() >> v.y() >> v.z())) throw std::invalid_argument(where + ": expected three numbers");
  if (!v.allFinite()) throw std::invalid_argument(where + ": values must be finite");
  return v;
}

void placement(const tinyxml2::XMLElement* origin, const std::string& where, Mat3& R, Vec3& t) {
  R.setIdentity();
  t.setZero();
  if (origin == nullptr) return;
  t = triple(origin->Attribute("xyz"), where + " origin xyz", Vec3::Zero());
  const Vec3 rpy = triple(origin->Attribute("rpy"), where + " origin rpy", Vec3::Zero());
  R = (Eigen::AngleAxisd(rpy.z(), Vec3::UnitZ()) * Eigen::AngleAxisd(rpy.y(), Vec3::UnitY()) *
       Eigen::AngleAxisd(rpy.x(), Vec3::UnitX()))
          .toRotationMatrix();
}

}  // namespace

Model read_urdf(const std::string& xml, const std::vector<MarkerSpec>& markers) {
  tinyxml2::XMLDocument document;
  if (document.Parse(xml.c_str(), xml.size()) != tinyxml2::XML_SUCCESS)
    throw std::invalid_argument(std::string("URDF: not XML (") + document.ErrorStr() + ")");
  const tinyxml2::XMLElement* robot = document.FirstChildElement("robot");
  if (robot == nullptr) throw std::invalid_argument("URDF: no <robot> element");
  std::vector<std::string> links;
  for (auto* e = robot->FirstChildElement("link"); e; e = e->NextSiblingElement("link")) {
    const char* name = e->Attribute("name");
    if (name == nullptr) throw std::invalid_argument("URDF: a <link> without a name");
    links.emplace_back(name);
  }
  std::map<std::string, std::map<std::string, UrdfJoint>> children;  // parent link -> joint name -> joint
  std::map<std::string, std::string> parent_of;
  for (auto* e = robot->FirstChildElement("joint"); e; e = e->NextSiblingElement("joint")) {
    UrdfJoint joint;
    const char* name = e->Attribute("name");
    const char* type = e->Attribute("type");
    if (name == nullptr || type == nullptr) throw std::invalid_argument("URDF: a <joint> without a name or type");
    joint.name = name;
    joint.type = type;
    const std::string where = "URDF joint " + joint.name;
    const auto* parent = e->FirstChildElement("parent");
    const auto* child = e->FirstChildElement("child");
    if (!parent || !child || !parent->Attribute("link") || !child->Attribute("link"))
      throw std::invalid_argument(where + ": needs <parent link=...> and <child link=...>");
    joint.parent = parent->Attribute("link");
    joint.child = child->Attribute("link");
    placement(e->FirstChildElement("origin"), where, joint.rotation, joint.translation);
    if (const auto* axis = e->FirstChildElement("axis")) joint.axis = triple(axis->Attribute("xyz"), where + " axis", Vec3::UnitX());
    if (joint.type != "fixed") {
      if (joint.axis.norm() < 1e-12) throw std::invalid_argument(where + ": zero axis");
      joint.axis.normalize();
    }
    if (joint.type == "revolute" || joint.type == "prismatic") {
      const auto* limit = e->FirstChildElement("limit");
      if (limit == nullptr) throw std::invalid_argument(where + ": a " + joint.type + " joint needs <limit>");
      joint.lower = limit->DoubleAttribute("lower", 0.0);
      joint.upper = limit->DoubleAttribute("upper", 0.0);
    } else if (joint.type != "continuous" && joint.type != "fixed") {
      throw std::invalid_argument(where + ": type " + joint.type + " is not supported");
    }
    if (const auto* mimic = e->FirstChildElement("mimic")) {
      const char* followed = mimic->Attribute("joint");
      if (followed == nullptr || joint.name == followed) throw std::invalid_argument(where + ": <mimic> needs another joint=");
      joint.mimic = followed;
      joint.scaling = mimic->DoubleAttribute("multiplier", 1.0);
      joint.offset = mimic->DoubleAttribute("offset", 0.0);
      if (!std::isfinite(joint.scaling) || !std::isfinite(joint.offset))
        throw std::invalid_argument(where + ": <mimic> multiplier and offset must be finite");
    }
    if (parent_of.count(joint.child)) throw std::invalid_argument(where + ": link " + joint.child + " has two parents");
    parent_of[joint.child] = joint.parent;
    children[joint.parent][joint.name] = joint;
  }
  std::string root;
  for (const std::string& link : links)
    if (!parent_of.count(link)) {
      if (!root.empty()) throw std::invalid_argument("URDF: two root links, " + root + " and " + link);
      root = link;
    }
  if (root.empty()) throw std::invalid_argument("URDF: no root link (a cycle)");

  // depth-first from the root: each link's frame as (joint index, placement in that joint's frame)
  struct LinkFrame {
    int joint;
    Mat3 R;
    Vec3 t;
  };
  std::map<std::string, LinkFrame> frames;
  std::vector<Joint> joints;
  std::vector<std::string> followed;  // per joint, the name its <mimic> follows
  // pre-order: a joint, then its child link's subtree, then the next sibling (as Pinocchio's parser)
  std::function<void(const std::string&, const LinkFrame&)> visit = [&](const std::string& link, const LinkFrame& frame) {
    frames[link] = frame;
    const auto found = children.find(link);
    if (found == children.end()) return;
    for (const auto& [name, j] : found->second) {
      const Mat3 R = frame.R * j.rotation;
      const Vec3 t = frame.R * j.translation + frame.t;
      if (j.type == "fixed") {
        visit(j.child, {frame.joint, R, t});
        continue;
      }
      Joint joint;
      joint.name = j.name;
      joint.parent = frame.joint;
      joint.rotation = R;
      joint.translation = t;
      joint.axis = j.axis;
      joint.type = j.type == "prismatic" ? JointType::Prismatic
                   : j.type == "continuous" ? JointType::Continuous
                                            : JointType::Revolute;
      joint.lower = j.lower;
      joint.upper = j.upper;
      joint.scaling = j.scaling;
      joint.offset = j.offset;
      joints.push_back(joint);
      followed.push_back(j.mimic);
      visit(j.child, {static_cast<int>(joints.size()) - 1, Mat3::Identity(), Vec3::Zero()});
    }
  };
  visit(root, {-1, Mat3::Identity(), Vec3::Zero()});
  for (std::size_t j = 0; j < joints.size(); ++j) {  // mimic joints: the index of the joint they follow
    if (followed[j].empty()) continue;
    const auto it = std::find_if(joints.begin(), joints.end(), [&](const Joint& other) { return other.name == followed[j]; });
    if (it == joints.end())
      throw std::invalid_argument("URDF joint " + joints[j].name + ": <mimic> follows " + followed[j] + ", not a moving joint");
    joints[j].mimic = static_cast<int>(it - joints.begin());
  }
  std::vector<Marker> placed;
  for (const MarkerSpec& spec : markers) {
    const auto frame = frames.find(spec.link);
    if (frame == frames.end()) throw std::invalid_argument("marker " + spec.name + ": link " + spec.link + " not in the URDF");
    placed.push_back({spec.name, frame->second.joint, frame->second.R * spec.position + frame->second.t});
  }
  return Model(std::move(joints), std::move(placed));
}

Model read_urdf_file(const std::string& path, const std::vector<MarkerSpec>& markers) {
  std::ifstream file(path);
  if (!file) throw std::invalid_argument(path + ": cannot read the file");
  std::stringstream text;
  text << file.rdbuf();
  return read_urdf(text.str(), markers);
}

}  // namespace vvstrack
