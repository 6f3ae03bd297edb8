#pragma once
// Errors of the storage layer. Storage throws: a bad file ends the operation
// that read it, and the message names the file and the field (or byte) so a
// person can fix it. The daemon and the CLI catch at one boundary.

#include <stdexcept>
#include <string>

namespace capwatch::storage {

// A file that breaks its format: wrong type, missing field, bad image.
class FormatError : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

// The file system refused: cannot create, write or rename.
class IoError : public std::runtime_error {
public:
    using std::runtime_error::runtime_error;
};

} // namespace capwatch::storage
