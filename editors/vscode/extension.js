// The rdsl extension: starts `rdsl lsp` (docs/lsp.md) for every .rdl file and stops it with VS Code.
"use strict";

const vscode = require("vscode");
const { LanguageClient } = require("vscode-languageclient/node");

let client;

function serverOptions() {
  const config = vscode.workspace.getConfiguration("rdsl");
  const [command, ...args] = config.get("server.command", ["rdsl", "lsp"]);
  const maxStates = config.get("maxStates");
  if (maxStates) {
    args.push("--max-states", String(maxStates));
  }
  for (const folder of config.get("importPath", [])) {
    args.push("--import-path", folder);
  }
  // Diagnostics name imported files relative to the server's folder: the workspace's.
  const folders = vscode.workspace.workspaceFolders;
  const cwd = folders && folders.length ? folders[0].uri.fsPath : undefined;
  return { command, args, options: { cwd } };
}

function activate(context) {
  const clientOptions = {
    documentSelector: [
      { scheme: "file", language: "rdsl" },
      { scheme: "untitled", language: "rdsl" },
    ],
  };
  client = new LanguageClient("rdsl", "rdsl language server", serverOptions(), clientOptions);
  client.start();
  context.subscriptions.push({ dispose: () => client && client.stop() });
}

function deactivate() {
  return client ? client.stop() : undefined;
}

module.exports = { activate, deactivate };
