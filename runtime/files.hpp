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

// Empty when a file can be created and written (4 KiB) in the folder `dir`, else the
// reason, naming the path (read-only file system, no permission, full disk, file size
// limit). The probe file is removed again.
std::string write_probe(const std::filesystem::path& dir);

}  // namespace dempack
