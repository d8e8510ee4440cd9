// Small file helpers shared by the run driver, ensembles, the study and `analyze`.
#pragma once

#include <filesystem>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

namespace dempack {

// Whole file as text; throws std::runtime_error naming the path.
std::string read_text_file(const std::filesystem::path& path);

// Parsed JSON of a regular file, or nothing when it is missing or does not parse.
std::optional<nlohmann::json> read_json_file(const std::filesystem::path& path);

// Writes `text` to a temporary file beside `path` (named with the process id, so that
// concurrent writers never share one), then renames it over `path`: readers see the old
// file or the new one, never a part. Throws std::runtime_error naming the path.
void write_text_atomically(const std::filesystem::path& path, const std::string& text);

}  // namespace dempack
