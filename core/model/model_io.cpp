// Model files: safetensors with the config JSON in the metadata. Kept apart from model.cpp so
// a program that never reads or writes weights does not link the safetensors reader.
#include "core/model/model.h"

namespace dice {

namespace {
const char* kFormat = "dice-model-v1";
// Optional, so files written before it load as before (with the built-in selection defaults).
const char* kSelectionKey = "dice_selection";
}

DiceModel DiceModel::load(const std::string& path) {
  return from_tensor_file(read_safetensors(path), path);
}

DiceModel DiceModel::from_tensor_file(TensorFile file, const std::string& path) {
  const auto format = file.metadata.find("format");
  if (format == file.metadata.end() || format->second != kFormat)
    fail(path + ": not a dice model (metadata \"format\" is " +
         (format == file.metadata.end() ? std::string("missing") : "\"" + format->second + "\"") +
         ", expected \"" + kFormat + "\"); re-run `dice train` or pass a dice weights file");
  const auto config_text = file.metadata.find("dice_config");
  if (config_text == file.metadata.end())
    fail(path + ": metadata lacks \"dice_config\" (the model config); re-run `dice train`");
  const ModelConfig config = ModelConfig::from_json_text(config_text->second, path);
  std::optional<SelectionSettings> selection;
  if (const auto it = file.metadata.find(kSelectionKey); it != file.metadata.end())
    selection = SelectionSettings::from_json_text(it->second, path);
  file.metadata.clear();
  DiceModel model(config, std::move(file), path);
  model.set_selection_defaults(std::move(selection));
  return model;
}

void DiceModel::save(const std::string& path) const {
  TensorFile file = weights_;
  file.metadata["format"] = kFormat;
  file.metadata["dice_config"] = config_.to_json_text();
  if (selection_) file.metadata[kSelectionKey] = selection_->to_json_text();
  write_safetensors(file, path);
}

}  // namespace dice
