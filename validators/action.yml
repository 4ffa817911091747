name: Validate Myosolid muscle documents
description: Installs the Myosolid reference validator and checks *.myosolid.json files; uploads JUnit and SARIF reports.
inputs:
  paths:
    description: Files or folders to validate (folders are searched recursively for *.myosolid.json)
    required: false
    default: "."
  strict:
    description: Apply the strict profile and fail on warnings ("true" or "false")
    required: false
    default: "false"
  version:
    description: pip requirement for the validator, e.g. a wheel or "myosolid @ git+URL@COMMIT"; empty (the default) installs the validator from the repository and ref of this action
    required: false
    default: ""
  python-version:
    description: Python version used to run the validator
    required: false
    default: "3.12"
outputs:
  junit:
    description: Path of the JUnit XML report
    value: ${{ steps.run.outputs.junit }}
  sarif:
    description: Path of the SARIF 2.1.0 report
    value: ${{ steps.run.outputs.sarif }}
runs:
  using: composite
  steps:
    - uses: actions/setup-python@v5
      with:
        python-version: ${{ inputs.python-version }}
    - name: Install the Myosolid validator
      id: install
      shell: bash
      run: |
        if [ -n "${{ inputs.version }}" ]; then
          python -m pip install --quiet "${{ inputs.version }}"
        else
          python -m pip install --quiet "${{ github.action_path }}/.."
        fi
    - name: Validate
      id: run
      shell: bash
      run: |
        strict=""
        if [ "${{ inputs.strict }}" = "true" ]; then strict="--strict"; fi
        mkdir -p myosolid-reports
        echo "junit=myosolid-reports/myosolid.junit.xml" >> "$GITHUB_OUTPUT"
        echo "sarif=myosolid-reports/myosolid.sarif" >> "$GITHUB_OUTPUT"
        set +e
        myosolid validate ${{ inputs.paths }} $strict --format sarif -o myosolid-reports/myosolid.sarif > /dev/null
        myosolid validate ${{ inputs.paths }} $strict --format junit -o myosolid-reports/myosolid.junit.xml
        status=$?
        exit $status
